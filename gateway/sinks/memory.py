"""A sink that keeps everything in memory: for scripts, notebooks and tests."""

from __future__ import annotations

from pedalcal.protocol import Message, Sample

from ..dispatch import Event, Listener


class MemorySink(Listener):
    """Keeps every raw chunk, message and event it is given.

    Attributes
    ----------
    raw : bytearray
        The link's bytes, as read.
    messages : list of Message
    timed : list of (Message, float)
        Each message with the host time it was read (``time.time()``, s).
    events : list of Event
    started, stopped : int
        How often ``on_start`` and ``stop`` were called.
    """

    def __init__(self) -> None:
        self.raw = bytearray()
        self.messages: list[Message] = []
        self.timed: list[tuple[Message, float]] = []
        self.events: list[Event] = []
        self.started = 0
        self.stopped = 0

    def on_start(self, gateway) -> None:
        self.started += 1

    def on_raw(self, data: bytes, t_host_s: float) -> None:
        self.raw += data

    def on_message(self, message: Message, t_host_s: float) -> None:
        self.messages.append(message)
        self.timed.append((message, t_host_s))

    def on_event(self, event: Event) -> None:
        self.events.append(event)

    def stop(self) -> None:
        self.stopped += 1

    def samples(self) -> list[Sample]:
        """The SAMPLE messages so far, in order."""
        return [m for m in self.messages if isinstance(m, Sample)]

    def kinds(self) -> list[str]:
        """The kinds of the events so far, in order."""
        return [e.kind for e in self.events]
