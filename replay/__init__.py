"""pedalcal.replay: the fake meter and playback, so everything runs without hardware.

- :mod:`.profiles`: ride profiles (real rides, synthetic segments).
- :mod:`.physics`: a rider on the crank and the unit's sensors → engineering
  readings (``simulate_ride``, ``simulate_static``, ``UnitParams``).
- :mod:`.meter`: the firmware (``FakeMeter``): wire bytes out, commands answered.
- :mod:`.pty`: the fake meter on a real pseudo-terminal (``PtyServer``, ``serve_demo``).
- :mod:`.player` (recordings played back) and :mod:`.fake_ant` (a fake ANT stick).
"""
