"""pedalcal.gateway.sinks."""
