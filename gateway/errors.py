"""Errors of the gateway, each with the CLI exit status it maps to (spec/cli.md)."""

from pedalcal.protocol.errors import PedalcalError


class GatewayError(PedalcalError):
    exit_code = 3


class UsageError(GatewayError):
    """Bad usage or unreadable input: exit 2."""

    exit_code = 2


class InputError(UsageError):
    """A file that cannot be read or is not what its extension says."""


class LinkError(GatewayError):
    """The serial link failed (cannot open, went away): exit 3."""


class CommandTimeout(LinkError):
    """No ACK after every retry."""


class DeviceError(GatewayError):
    """The unit answered a command with a non-OK ACK: exit 3."""

    def __init__(self, message: str, result: int | None = None):
        super().__init__(message)
        self.result = result


class ProcedureFailed(GatewayError):
    """The procedure ran and failed (a static check, no usable data): exit 1."""

    exit_code = 1
