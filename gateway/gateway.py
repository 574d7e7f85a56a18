"""The live gateway: one link, one reader thread, a decoder, a dispatcher.

``start()`` opens the link, starts the listeners and the reader thread, and
asks the unit for INFO and CALIBRATION (its boot messages may have been
missed). The reader feeds every chunk of bytes to the listeners and to the
:class:`~pedalcal.protocol.StreamDecoder`, and every decoded message to the
command client, the device clock and the listeners.

When the port goes away the reader says so (an event), closes it, tries to
reopen it every ``reconnect_s`` and, once back, resets the decoder, counts
the samples lost in the gap and carries on; listeners keep running, so
nothing already recorded is lost. ``stop()`` ends the thread and stops every
listener so their files are complete.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pedalcal.protocol import (
    MAX_ENCODED_FRAME,
    Ack,
    Calibration,
    GetCalibration,
    GetInfo,
    Info,
    Message,
    Sample,
    SetStream,
    Status,
    StreamDecoder,
)

from .clock import DeviceClock
from .commands import CommandClient
from .dispatch import Dispatcher, Event, Listener, ReaderGateway
from .errors import GatewayError, LinkError
from .link import DEFAULT_BAUD, LinkLost, SerialLink

log = logging.getLogger(__name__)

T_US_MODULO = 1 << 32
SEQ_MODULO = 1 << 16
HELLO_TRIES = 3
HELLO_RETRY_S = 0.25


@dataclass
class GatewayStats:
    """Link statistics beyond the decoder's own counts."""

    connects: int = 0
    disconnects: int = 0
    gaps: int = 0
    gap_lost_samples: int = 0  # samples the unit sent while the link was down
    down_s: float = 0.0  # total time without a link
    restarts: int = 0  # reconnects after which the unit had restarted its clock
    join_partial: int = 0  # connects that began in the middle of a frame (not wire errors)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass
class _Hello:
    """One command of the connect handshake, sent without blocking the reader."""

    make: Callable[[int], Any]
    done: bool = False
    tries: int = 0
    next_s: float = 0.0


class Gateway(ReaderGateway):
    """The live gateway to one unit.

    Parameters
    ----------
    url : str
        Port (device path, pty path, ``socket://host:port``, ``loop://``).
    baud : int
    listeners : list of Listener
        Sinks; called in the reader thread (see :mod:`pedalcal.gateway.dispatch`).
    reconnect_s : float
        Seconds between attempts to reopen a lost port.
    start_stream : bool
        Also send SET_STREAM 1 on every connect (the monitor wants samples).
    read_timeout_s : float
        Longest wait of one read; bounds how late the reader notices ``stop()``.

    Nothing is opened and no thread starts until :meth:`start`.
    """

    def __init__(self, url: str, baud: int = DEFAULT_BAUD, listeners: list[Listener] | None = None,
                 reconnect_s: float = 1.0, *, start_stream: bool = False,
                 read_timeout_s: float = 0.1, link: SerialLink | None = None) -> None:
        self.url = url
        self.baud = baud
        self.reconnect_s = reconnect_s
        self.start_stream = start_stream
        self.link = link or SerialLink(url, baud, read_timeout_s)
        self.dispatcher = Dispatcher(listeners)
        self.decoder = StreamDecoder()
        self.clock = DeviceClock()
        self.commands = CommandClient(self._write)
        self.stats = GatewayStats()
        self.info: Info | None = None
        self.calibration: Calibration | None = None
        self.status: Status | None = None
        self.connected = threading.Event()
        self.hello_done = threading.Event()
        self.t_start_s: float | None = None
        self.error: BaseException | None = None  # set if the reader thread died
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._hello: list[_Hello] = []
        self._last_sample: tuple[int, int, int, float] | None = None  # seq, t_us, t_dev, host
        self._resuming = False
        self._t_base_us = 0  # keeps t_device_us continuous across reconnects
        self._t_lost_s: float | None = None
        self._started = False
        self._joining = True  # the first bytes after opening may be the tail of a frame
        self._join_buf = bytearray()
        self._streaming = False  # a sample seen since the last connect
        self._hello_kinds: dict[type, _Hello] = {}

    # -- life cycle --------------------------------------------------------------

    def start(self, hello_timeout_s: float = 1.0) -> Gateway:
        """Open the link, start the listeners and the reader, ask for INFO and CALIBRATION.

        Waits up to ``hello_timeout_s`` for the unit's answers (0: do not wait);
        a silent unit is reported by a warning event, not an error.

        Raises
        ------
        LinkError
            The port cannot be opened.
        """
        if self._started:
            raise GatewayError("gateway already started")
        self.link.open()  # raises LinkError: no files are opened for a port that is not there
        self._started = True
        self.t_start_s = time.time()
        self.stats.connects += 1
        self.dispatcher.start(self)
        self._event("connected", f"connected to {self.url}")
        self.connected.set()
        self._begin_hello()
        self._thread = threading.Thread(target=self._run, name="pedalcal-reader", daemon=True)
        self._thread.start()
        if hello_timeout_s > 0:
            self.hello_done.wait(hello_timeout_s)
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the reader, close the link and stop every listener (files complete)."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)
        self.link.close()
        self.connected.clear()
        self.dispatcher.stop()

    @property
    def lost_samples(self) -> int:
        """Samples lost on the wire (sequence gaps) plus those lost while unplugged."""
        return self.decoder.stats.lost_samples + self.stats.gap_lost_samples

    def event(self, kind: str, text: str, level: str = "info", **data: Any) -> None:
        """Send a gateway event to every listener (from the reader thread or a procedure)."""
        self._event(kind, text, level, **data)

    # -- the reader thread ------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if not self.link.is_open and not self._reopen():
                    continue
                try:
                    data = self.link.read()
                except LinkLost as exc:
                    self._lost(exc)
                    continue
                if data:
                    self._feed(data, time.time())
                if self._hello:
                    self._poll_hello(time.monotonic())
        except Exception as exc:  # noqa: BLE001 - a bug here must not pass silently
            log.exception("reader thread failed")
            self.error = exc
            self._event("reader_error", f"the reader stopped: {type(exc).__name__}: {exc}",
                        "error")

    def _feed(self, data: bytes, t_host_s: float) -> None:
        self.dispatcher.raw(data, t_host_s)
        if self._joining:
            data = self._join(data, t_host_s)
        for msg in self.decoder.feed(data):
            self._handle(msg, t_host_s)
        with self._cond:
            self._cond.notify_all()

    def _join(self, data: bytes, t_host_s: float) -> bytes:
        """The bytes up to the first 0x00 after (re)opening may be the tail of a frame.

        Opening a port drops what was waiting, so we usually join mid-frame: a
        bad first fragment is counted in ``stats.join_partial``, not as a wire
        error. A good first frame is kept.
        """
        end = data.find(0)
        if end < 0:
            if len(data) > MAX_ENCODED_FRAME:
                self._joining = False  # no delimiter at all: let the decoder judge it
                return data
            self._join_buf += data
            if len(self._join_buf) > MAX_ENCODED_FRAME:
                self._joining = False
                data, self._join_buf = bytes(self._join_buf), bytearray()
                return data
            return b""
        self._joining = False
        head = bytes(self._join_buf) + data[:end + 1]
        self._join_buf = bytearray()
        before = Counter(self.decoder.stats.errors)
        for msg in self.decoder.feed(head):
            self._handle(msg, t_host_s)
        new = self.decoder.stats.errors - before
        if new:
            self.decoder.stats.errors.subtract(new)
            self.decoder.stats.errors += Counter()  # drop the zero entries
            self.stats.join_partial += 1
        return data[end + 1:]

    def _handle(self, msg: Message, t_host_s: float) -> None:
        if isinstance(msg, Sample):
            if self._resuming:
                msg = self._resume(msg, t_host_s)
            elif self._t_base_us:
                msg = dataclasses.replace(msg, t_device_us=msg.t_device_us + self._t_base_us)
            self._last_sample = (msg.seq, msg.t_us, msg.t_device_us, t_host_s)
            self.clock.update(msg.t_device_us, t_host_s)
            if not self._streaming:
                self._streaming = True
                self._event("streaming", f"samples arriving from {self.url}")
        elif isinstance(msg, Info):
            self.info = msg
            self._hello_answered(GetInfo)
        elif isinstance(msg, Calibration):
            self.calibration = msg
            self._hello_answered(GetCalibration)
        elif isinstance(msg, Status):
            self.status = msg
        elif isinstance(msg, Ack) and msg.command_type == SetStream.TYPE:
            self._hello_answered(SetStream)
        self.commands.handle(msg)
        self.dispatcher.message(msg, t_host_s)

    def _lost(self, exc: Exception) -> None:
        self.link.close()
        self.connected.clear()
        self.stats.disconnects += 1
        self._t_lost_s = time.time()
        self._hello = []
        self._event("disconnected", f"{exc}; trying to reopen every {self.reconnect_s:g} s",
                    "warning")

    def _reopen(self) -> bool:
        if self._stop.wait(self.reconnect_s):
            return False
        try:
            self.link.open()
        except LinkError:
            return False
        down_s = time.time() - (self._t_lost_s or time.time())
        self.stats.connects += 1
        self.stats.down_s += down_s
        # a partial frame from before the gap is garbage now; the unit may have rebooted
        self.decoder.reset()
        self._joining, self._join_buf = True, bytearray()
        self._streaming = False
        self._resuming = self._last_sample is not None
        self._event("reconnected", f"reconnected to {self.url} after {down_s:.1f} s",
                    down_s=round(down_s, 3))
        self.connected.set()
        self._begin_hello()
        return True

    def _resume(self, msg: Sample, t_host_s: float) -> Sample:
        """First sample after a reconnect: count the gap and keep device time continuous."""
        self._resuming = False
        seq0, t_us0, t_dev0, host0 = self._last_sample
        host_gap_s = t_host_s - host0
        rate_hz = (self.info.rate_hz if self.info and self.info.rate_hz else 100)
        dev_dt_us = (msg.t_us - t_us0) % T_US_MODULO
        dt_lost = max(0, round(dev_dt_us * rate_hz / 1e6) - 1)
        seq_lost = (msg.seq - seq0 - 1) % SEQ_MODULO
        # the same clock kept running if its advance matches the host's and the sequence
        continuous = dev_dt_us * 1e-6 <= host_gap_s + 0.5 and (
            dev_dt_us * 1e-6 > 0.9 * SEQ_MODULO / rate_hz
            or abs(seq_lost - dt_lost) <= max(2, 0.02 * dt_lost)
        )
        if continuous:
            lost = seq_lost if abs(seq_lost - dt_lost) <= max(2, 0.02 * dt_lost) else dt_lost
            t_dev = t_dev0 + dev_dt_us
        else:  # the unit restarted: its clock and counter began again
            lost = max(0, round(host_gap_s * rate_hz) - 1)
            t_dev = t_dev0 + round(host_gap_s * 1e6)
            self.stats.restarts += 1
            self.clock.reset()
        self._t_base_us = t_dev - msg.t_device_us
        self.stats.gaps += 1
        self.stats.gap_lost_samples += lost
        how = "" if continuous else " (the unit restarted; estimated from the host clock)"
        self._event("gap", f"{lost} samples lost while the link was down "
                    f"({host_gap_s:.1f} s){how}", "warning", lost_samples=lost,
                    gap_s=round(host_gap_s, 3), restarted=not continuous)
        return dataclasses.replace(msg, t_device_us=t_dev, lost_before=lost)

    # -- connect handshake --------------------------------------------------------

    def _begin_hello(self) -> None:
        self.hello_done.clear()
        hello = [_Hello(lambda s: GetInfo(s)), _Hello(lambda s: GetCalibration(s))]
        if self.start_stream:
            hello.append(_Hello(lambda s: SetStream(s, 1)))
        self._hello = hello
        self._hello_kinds = {GetInfo: hello[0], GetCalibration: hello[1]}
        if self.start_stream:
            self._hello_kinds[SetStream] = hello[2]
        self._poll_hello(time.monotonic())

    def _hello_answered(self, kind: type) -> None:
        item = self._hello_kinds.get(kind)
        if item is not None:
            item.done = True

    def _poll_hello(self, now_s: float) -> None:
        open_items = [h for h in self._hello if not h.done]
        for item in open_items:
            if now_s < item.next_s:
                continue
            if item.tries >= HELLO_TRIES:
                item.done = True
                cmd = item.make(0)
                self._event("no_answer", f"the unit did not answer {cmd.NAME.upper()} "
                            f"({HELLO_TRIES} tries)", "warning", command=cmd.NAME)
                continue
            item.tries += 1
            item.next_s = now_s + HELLO_RETRY_S
            try:
                self.commands.send_nowait(item.make(self.commands.next_seq()))
            except LinkError:
                return  # the reader notices the loss on its next read
        if all(h.done for h in self._hello):
            self._hello = []
            self.hello_done.set()
            with self._cond:
                self._cond.notify_all()

    # -- helpers ----------------------------------------------------------------

    def _write(self, data: bytes) -> None:
        self.link.write(data)

    def _event(self, kind: str, text: str, level: str = "info", **data: Any) -> None:
        self.dispatcher.event(Event(kind, text, time.time(), level, dict(data)))
        with self._cond:
            self._cond.notify_all()
