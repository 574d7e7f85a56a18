"""Running a live session to its end, for either link: the monitor's loop and its result.

One place for what the wired and the ANT monitors share: SIGINT and SIGTERM
end the run as ``--duration`` does (the caller then stops the session, so
every file is complete), and a reader that died ends it too.
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

#: the monitor's sinks take their data in batches, four times a second
#: (:class:`~pedalcal.gateway.sinks.batch.Batched`), so its reader may gather what comes
#: in this long into one read: a tenth of the wake-ups at 100 Hz, each costing more
#: than decoding its frame (on an idle machine 0.05 s left the whole monitor at 2.65 %
#: of a core, 0.1 s at 1.87 %: bench/live.py). A command's reply ends a gather at once
#: (``ReaderThread.hurry``).
GATHER_S = 0.1


@contextlib.contextmanager
def on_signals(handler: Callable[[int, Any], None]) -> Iterator[None]:
    """``handler`` takes SIGINT and SIGTERM while inside (the old handlers come back after).

    Both explicitly: a process started in the background inherits SIGINT ignored, and
    Python then never raises KeyboardInterrupt. Outside the main thread signals cannot
    be handled: nothing changes there.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[threading.Event]:
    """SIGINT and SIGTERM set ``stop`` while inside (:func:`on_signals`).

    Outside the main thread ``stop`` is only set by its owner.
    """
    with on_signals(lambda signum, frame: stop.set()):
        yield stop


def run_until(session: Any, stop: threading.Event, duration_s: float | None = None,
              tick: Callable[[], None] | None = None, tick_s: float = 0.25) -> float:
    """Wait for ``duration_s``, for ``stop``, or for the session's reader to fail.

    Parameters
    ----------
    session : LinkSession
        A started session (its ``error`` ends the run).
    stop : threading.Event
    duration_s : float, optional
        Seconds to run; None: until ``stop``.
    tick : callable, optional
        Called every ``tick_s`` seconds (the live view).
    tick_s : float

    Returns
    -------
    float
        Seconds it ran.
    """
    t0 = time.monotonic()
    while True:
        left = None if duration_s is None else duration_s - (time.monotonic() - t0)
        if left is not None and left <= 0:
            break
        # without a view to draw, wake once a second only (to notice a failed reader)
        every = tick_s if tick is not None else max(tick_s, 1.0)
        if stop.wait(every if left is None else min(every, left)) or session.error is not None:
            break
        if tick is not None:
            tick()
    return time.monotonic() - t0


def unit_spoke(frames: dict) -> bool:
    """True if any device-to-host frame came (our own commands echoed back do not count)."""
    from pedalcal.protocol import HOST_COMMANDS

    ours = {cls.NAME for cls in HOST_COMMANDS}
    return any(n for name, n in frames.items() if name not in ours)


def device_summary(gateway: Any, console: Any, estimator: Any, duration_s: float) -> dict:
    """The wired monitor's JSON result: exactly the keys of spec/cli.md.

    ``alpha_deg``/``sigma_deg`` are the online estimate (null without one);
    ``mean_power_w`` is the estimator's (with its α) or else from the stored α.
    """
    st = gateway.decoder.stats
    latest = getattr(estimator, "latest", None) if estimator is not None else None
    state = console.update()
    mean_power = getattr(latest, "mean_power_w", None) if latest is not None else None
    if mean_power is None:
        mean_power = state.mean_power_w
    return {
        "frames": dict(st.frames),
        "errors": dict(st.errors),
        "lost_samples": int(gateway.lost_samples),
        "duration_s": round(duration_s, 3),
        "alpha_deg": _float(getattr(latest, "alpha_deg", None)),
        "sigma_deg": _float(getattr(latest, "sigma_deg", None)),
        "mean_power_w": _float(mean_power),
    }


def _float(value: Any) -> float | None:
    if value is None:
        return None
    value = float(value)
    return value if value == value else None  # NaN is not JSON
