"""Whole frames: ``COBS(version ‖ type ‖ payload ‖ crc32) ‖ 0x00``."""

from __future__ import annotations

import struct
import zlib

from . import cobs
from .errors import CrcError, OversizeError, ShortFrameError, VersionError
from .messages import MESSAGE_TYPES, PROTOCOL_VERSION, Message, Unknown

MAX_ENCODED_FRAME = 300  # bytes before the 0x00, spec/protocol.md
_CRC = struct.Struct("<I")


def encode_frame(message_type: int, payload: bytes, version: int = PROTOCOL_VERSION) -> bytes:
    """Wire bytes of one frame, the trailing 0x00 included."""
    body = bytes((version, message_type)) + payload
    return cobs.encode(body + _CRC.pack(zlib.crc32(body))) + b"\x00"


def encode(message: Message) -> bytes:
    """Wire bytes of ``message``, the trailing 0x00 included.

    Raises
    ------
    EncodeError
        A field does not fit its wire type.
    """
    msg_type = message.message_type if isinstance(message, Unknown) else message.TYPE
    return encode_frame(msg_type, message.payload())


def unframe(encoded: bytes) -> tuple[int, bytes]:
    """Check one frame (without its 0x00) and return ``(type, payload)``.

    Raises
    ------
    ProtocolError
        One of its subclasses, naming what is wrong (oversize, COBS, short, CRC,
        version).
    """
    if len(encoded) > MAX_ENCODED_FRAME:
        raise OversizeError(f"frame of {len(encoded)} bytes, limit {MAX_ENCODED_FRAME}")
    data = cobs.decode(encoded)
    if len(data) < 6:
        raise ShortFrameError(f"frame of {len(data)} bytes after COBS, need at least 6")
    body, crc = data[:-4], _CRC.unpack_from(data, len(data) - 4)[0]
    if zlib.crc32(body) != crc:
        raise CrcError(f"CRC {crc:08x} does not match {zlib.crc32(body):08x}")
    if body[0] != PROTOCOL_VERSION:
        raise VersionError(f"protocol version {body[0]}, this host speaks {PROTOCOL_VERSION}")
    return body[1], body[2:]


def decode(frame: bytes) -> Message:
    """Strictly decode one frame (with or without its trailing 0x00).

    Unknown types with a valid CRC come back as :class:`Unknown`.

    Raises
    ------
    ProtocolError
        The frame is malformed; the subclass names the kind.
    """
    raw = bytes(frame)
    encoded = raw[:-1] if raw.endswith(b"\x00") else raw
    msg_type, payload = unframe(encoded)
    cls = MESSAGE_TYPES.get(msg_type)
    if cls is None:
        return Unknown(msg_type, payload, raw=encoded + b"\x00")
    return cls.from_payload(payload, raw=encoded + b"\x00")
