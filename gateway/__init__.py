"""pedalcal.gateway."""
