"""pedalcal.estimator."""
