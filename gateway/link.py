"""The serial link: anything ``serial.serial_for_url`` opens.

Device paths (``/dev/ttyUSB0``, ``COM3``), pseudo-terminal paths,
``socket://host:port`` and ``loop://``. Nothing is opened in the constructor.
When the other end goes away pyserial raises ``SerialException`` from
``read``/``write`` and a plain ``OSError`` from ``in_waiting``: both become
:class:`LinkLost`, and the owner closes and reopens the link.
"""

from __future__ import annotations

import os
import re
import select
import threading

from .errors import LinkError

DEFAULT_BAUD = 115200
BAUD_RATES = (115200, 230400, 460800)  # what the unit accepts (spec/protocol.md)


class LinkLost(LinkError):
    """The port went away while in use (unplugged, device reset, pty closed)."""


class SerialLink:
    """A byte pipe over pyserial, safe for one reader thread plus writers.

    Parameters
    ----------
    url : str
        Port name or pyserial URL.
    baud : int
        Baud rate (a pseudo-terminal ignores it).
    read_timeout_s : float
        How long one :meth:`read` waits for the first byte, seconds. This is
        also how often the reader thread gets a chance to do other work.
    """

    def __init__(self, url: str, baud: int = DEFAULT_BAUD, read_timeout_s: float = 0.02) -> None:
        self.url = url
        self.baud = baud
        self.read_timeout_s = read_timeout_s
        self._port = None
        self._inexact = False  # in_waiting is only 0/1 (socket://)
        self._fd: int | None = None  # POSIX tty: read it directly
        self._lock = threading.Lock()  # open/close/write; reads run unlocked in one thread

    @property
    def is_open(self) -> bool:
        port = self._port
        return port is not None and port.is_open

    def open(self) -> None:
        """Open the port.

        Raises
        ------
        LinkError
            The port does not exist, is busy, or the URL is not understood.
        """
        import serial  # pyserial

        with self._lock:
            if self.is_open:
                return
            try:
                port = serial.serial_for_url(
                    self.url, baudrate=self.baud, timeout=self.read_timeout_s,
                    write_timeout=1.0, do_not_open=True,
                )
                port.open()
                self._inexact = type(port).__module__.endswith("protocol_socket")
                # read a plain POSIX tty directly (not spy:// and the like, which log reads)
                fd = getattr(port, "fd", None)
                plain = os.name == "posix" and type(port).read is _posix_read()
                self._fd = fd if isinstance(fd, int) and plain else None
            except (serial.SerialException, OSError, ValueError) as exc:
                raise LinkError(f"cannot open {self.url}: {_reason(exc)}") from None
            self._port = port

    def close(self) -> None:
        """Close the port; safe to call when already closed or broken."""
        with self._lock:
            port, self._port = self._port, None
            self._fd = None
            if port is not None:
                try:
                    port.close()
                except Exception:  # noqa: BLE001 - a dead port may fail to close; it is gone anyway
                    pass

    def read(self) -> bytes:
        """Bytes waiting on the port, after at most ``read_timeout_s`` for the first one.

        Returns ``b""`` on timeout.

        Raises
        ------
        LinkLost
            The port went away (or is not open).
        """
        import serial

        port = self._port
        if port is None:
            raise LinkLost(f"{self.url} is not open")
        fd = self._fd
        if fd is not None:
            # a POSIX tty: one select and one read of whatever the burst holds (pyserial's
            # own read() selects again for every call)
            try:
                ready, _, _ = select.select([fd], [], [], self.read_timeout_s)
                if not ready:
                    return b""
                data = os.read(fd, 65536)
            except (BlockingIOError, InterruptedError):
                return b""  # woken without data after all
            except (OSError, ValueError) as exc:
                raise LinkLost(f"lost {self.url}: {_reason(exc)}") from None
            if not data:
                raise LinkLost(f"lost {self.url}: the device reports data but returns none "
                               "(disconnected?)")
            return data
        try:
            waiting = port.in_waiting
            data = port.read(waiting or 1)
            # after a wait for the first byte, fetch the rest of the burst; socket:// only
            # ever reports 1 waiting, so read it until it reports none
            while data and (not waiting or self._inexact) and len(data) < 65536:
                waiting = more = port.in_waiting
                if not more:
                    break
                data += port.read(more)
            return data
        except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
            # TypeError/AttributeError: pyserial's fd became None under a concurrent close
            raise LinkLost(f"lost {self.url}: {_reason(exc)}") from None

    def write(self, data: bytes) -> None:
        """Write all of ``data``.

        Raises
        ------
        LinkLost
            The port is closed or went away.
        """
        import serial

        with self._lock:
            port = self._port
            if port is None:
                raise LinkLost(f"{self.url} is not connected")
            try:
                port.write(data)
                port.flush()
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                raise LinkLost(f"cannot write to {self.url}: {_reason(exc)}") from None


def _posix_read():
    try:
        from serial.serialposix import Serial
    except ImportError:  # not on POSIX
        return None
    return Serial.read


def _reason(exc: BaseException) -> str:
    """The plain reason: pyserial wraps ``[Errno 2] could not open port X: [Errno 2] ...: 'X'``."""
    text = (str(exc).strip() or type(exc).__name__).splitlines()[0]
    errnos = list(re.finditer(r"\[Errno \d+\] ", text))
    if errnos:
        text = text[errnos[-1].end():]
        text = re.sub(r": '[^']*'$", "", text)
    return text
