"""The ``pedalcal`` command line (spec/cli.md). It only parses, builds and calls.

Each group of commands lives in its own ``cli_*`` module with a ``register(app)``
function. Heavy imports (numpy, scipy, rerun) happen inside the commands so that
``pedalcal --help`` stays instant.
"""

from __future__ import annotations

import sys

import typer

from pedalcal.protocol.errors import PedalcalError

from . import (
    cli_device,
    cli_estimate,
    cli_monitor,
    cli_replay,
    cli_simulate,
    cli_static,
    cli_units,
)

app = typer.Typer(
    name="pedalcal",
    help="Gateway and calibration tool for pedal-spindle power meters.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

for _module in (cli_monitor, cli_device, cli_estimate, cli_static, cli_units, cli_simulate,
                cli_replay):
    _module.register(app)


def fail(message: str, code: int) -> None:
    """Print one clear line on stderr and exit with ``code``."""
    print(f"pedalcal: {message}", file=sys.stderr)
    raise SystemExit(code)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the console script."""
    try:
        app(args=argv, prog_name="pedalcal", standalone_mode=True)
    except PedalcalError as exc:
        fail(str(exc), getattr(exc, "exit_code", 3))
    except KeyboardInterrupt:
        fail("interrupted", 130)


if __name__ == "__main__":
    main()
