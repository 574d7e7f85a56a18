"""One exception tree for all of pedalcal, rooted in :class:`PedalcalError`.

The protocol package is the lowest layer, so the root lives here; the other
packages subclass it (``gateway.errors``, ``estimator.errors``).
"""


class PedalcalError(Exception):
    """Base class of every error pedalcal raises on purpose."""


class ProtocolError(PedalcalError):
    """A frame or message that does not follow the wire protocol."""

    #: short name used when counting errors by kind
    kind = "protocol"


class CobsError(ProtocolError):
    kind = "cobs"


class ShortFrameError(ProtocolError):
    kind = "short"


class CrcError(ProtocolError):
    kind = "crc"


class VersionError(ProtocolError):
    kind = "version"


class LengthError(ProtocolError):
    """The payload length does not match the message type."""

    kind = "length"


class OversizeError(ProtocolError):
    kind = "oversize"


class EncodeError(ProtocolError, ValueError):
    """A message whose fields do not fit their wire types."""

    kind = "encode"
