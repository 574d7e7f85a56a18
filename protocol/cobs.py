"""COBS framing (Cheshire and Baker, 1999).

Uses the C extension of the ``cobs`` package; it agrees with the firmware on
the one corner case (a final block of 254 non-zero bytes gets no extra code
byte).
"""

from cobs import cobs as _cobs

from .errors import CobsError


def encode(data: bytes) -> bytes:
    """COBS-encode ``data``; the result holds no 0x00 (the delimiter is not added)."""
    return _cobs.encode(data)


def decode(data: bytes) -> bytes:
    """Decode one COBS block (without its 0x00 delimiter).

    Raises
    ------
    CobsError
        ``data`` is not a valid COBS encoding.
    """
    try:
        return _cobs.decode(data)
    except _cobs.DecodeError as exc:
        raise CobsError(str(exc)) from None
