"""Listeners and the dispatcher that feeds them (python-can's Listener/Notifier).

One reader thread pulls bytes off the link; the dispatcher hands each chunk
of raw bytes, each decoded message and each gateway event to every listener,
in that thread, in order. A listener must be quick; one that needs to do
slow work (plots, files) batches internally. A listener that raises is
reported once through an event and removed, so it cannot stop the others.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pedalcal.protocol import Message

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Event:
    """Something the gateway itself noticed: connect, disconnect, fault, alpha jump ...

    ``kind`` is a short machine name (``"connected"``, ``"disconnected"``,
    ``"reconnected"``, ``"gap"``, ``"listener_error"``, ``"alpha_jump"`` ...),
    ``text`` the line a person reads, ``data`` any numbers that go with it.
    """

    kind: str
    text: str
    t_host_s: float
    level: str = "info"  # "info", "warning", "error"
    data: dict[str, Any] = field(default_factory=dict)


class Listener:
    """Base class of sinks. Override what you need; every method is optional.

    Times: ``t_host_s`` is the host's ``time.time()`` when the bytes were read.
    """

    def on_start(self, gateway: Any) -> None:
        """Called once before the first data, from the thread that starts the gateway."""

    def on_raw(self, data: bytes, t_host_s: float) -> None:
        """Every chunk of bytes exactly as read from the link."""

    def on_message(self, message: Message, t_host_s: float) -> None:
        """Every decoded message."""

    def on_event(self, event: Event) -> None:
        """Every gateway event."""

    def stop(self) -> None:
        """Flush and close; called once at the end, also after errors and Ctrl-C."""


class Dispatcher:
    """Fan raw bytes, messages and events out to listeners."""

    def __init__(self, listeners: list[Listener] | None = None) -> None:
        self._listeners: list[Listener] = list(listeners or [])
        self._lock = threading.Lock()
        self._stopped = False

    @property
    def listeners(self) -> list[Listener]:
        return list(self._listeners)

    def add(self, listener: Listener) -> None:
        with self._lock:
            self._listeners.append(listener)

    def remove(self, listener: Listener) -> None:
        with self._lock:
            if listener in self._listeners:
                self._listeners.remove(listener)

    def start(self, gateway: Any) -> None:
        for listener in self.listeners:
            self._call(listener, "on_start", gateway)

    def raw(self, data: bytes, t_host_s: float) -> None:
        for listener in self._listeners:
            self._call(listener, "on_raw", data, t_host_s)

    def message(self, message: Message, t_host_s: float) -> None:
        for listener in self._listeners:
            self._call(listener, "on_message", message, t_host_s)

    def event(self, event: Event) -> None:
        for listener in self._listeners:
            self._call(listener, "on_event", event)

    def stop(self) -> None:
        """Stop every listener once, even if some raise."""
        if self._stopped:
            return
        self._stopped = True
        for listener in self.listeners:
            try:
                listener.stop()
            except Exception:  # noqa: BLE001 - one bad sink must not keep files open
                log.exception("listener %r failed to stop", listener)

    def _call(self, listener: Listener, name: str, *args: Any) -> None:
        try:
            getattr(listener, name)(*args)
        except Exception as exc:  # noqa: BLE001
            log.exception("listener %r failed in %s", listener, name)
            self.remove(listener)
            import time

            ev = Event("listener_error", f"{type(listener).__name__} stopped: {exc}",
                       time.time(), level="error")
            for other in self.listeners:
                try:
                    other.on_event(ev)
                except Exception:  # noqa: BLE001
                    pass


class ReaderGateway:
    """What every gateway shares: a reader thread, ``wait_for``, a context manager.

    Subclasses set ``_thread`` (in ``start()``) and ``_cond`` (a Condition the
    reader notifies after every message and event), and define ``start``/``stop``.
    """

    _thread: threading.Thread | None = None
    _cond: threading.Condition

    def start(self) -> ReaderGateway:  # pragma: no cover - every gateway defines it
        raise NotImplementedError

    def stop(self) -> None:  # pragma: no cover
        raise NotImplementedError

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait until ``predicate()`` is true, re-checked after every message and event.

        Returns the last value of the predicate (False on timeout).
        """
        with self._cond:
            return bool(self._cond.wait_for(predicate, timeout_s))
