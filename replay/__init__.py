"""pedalcal.replay."""
