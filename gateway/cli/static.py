"""`pedalcal static`: the hung-mass procedure on a live unit or a recording (spec/cli.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import UsageError
from .options import DbOpt

RECORDING_SUFFIXES = (".bin", ".csv", ".mcap")


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""

    @app.command("static")
    def static(
        source: Annotated[str, typer.Argument(
            help="A port (live unit) or a recording (.bin, .csv, .mcap).")],
        mass: Annotated[float, typer.Option(
            "--mass", help="The hung mass, kg: the certified value of the reference mass.")],
        write: Annotated[bool, typer.Option(
            "--write", help="Write the result to the unit (only if it passed).")] = False,
        write_fields: Annotated[str, typer.Option(
            "--write-fields", help="What --write writes: both, beta (factory) or alpha "
                                   "(bench).")] = "both",
        db: DbOpt = None,
        yes: Annotated[bool, typer.Option(
            "--yes", "-y", help="No prompts: wait for each condition, write without "
                                "asking.")] = False,
        json_out: Annotated[bool, typer.Option(
            "--json", help="One JSON object on stdout (with --loop: one line per unit).")
                            ] = False,
        still: Annotated[float, typer.Option(
            "--still", help="How long the loaded crank must stay still, s.")] = 5.0,
        bias_turn: Annotated[bool | None, typer.Option(
            "--bias-turn/--no-bias-turn",
            help="The slow hand turn that measures the accelerometer bias (live: on by "
                 "default; recording: used when present).")] = None,
        station: Annotated[str | None, typer.Option(
            "--station", help="Station name for the record (default: host name).")] = None,
        operator: Annotated[str | None, typer.Option(
            "--operator", help="Operator name (default: login).")] = None,
        mass_id: Annotated[str | None, typer.Option(
            "--mass-id", help="Id of the reference mass (its calibration certificate).")
                           ] = None,
        loop: Annotated[bool, typer.Option(
            "--loop", help="Unit after unit on one port until Ctrl-C: a new serial in INFO, "
                           "or the port going away and back, is the next unit.")] = False,
        record_dir: Annotated[Path | None, typer.Option(
            "--record-dir", help="Where each live procedure's MCAP goes (default: the user's "
                                 "data directory), named by serial and UUID.")] = None,
        mcap: Annotated[Path | None, typer.Option(
            "--mcap", help="Also log the whole session to this MCAP file.")] = None,
        rerun: Annotated[str | None, typer.Option(
            "--rerun", help="spawn, connect[=URL], serve or save=FILE.rrd.")] = None,
        baud: Annotated[int, typer.Option("--baud", help="Serial baud rate.")] = 115200,
        timeout: Annotated[float, typer.Option(
            "--timeout", help="Longest wait for each step, s.")] = 60.0,
        ant: Annotated[bool, typer.Option(
            "--ant", help="SOURCE is an ANT stick (live, through the unit's burst tunnel) or a "
            ".bin of ANT serial messages.")] = False,
    ) -> None:
        """The hung-mass procedure: α_true and β (paper section IV), checked and recorded."""
        code = run_static_command(
            source, mass, write=write, write_fields=write_fields, db=db, yes=yes,
            json_out=json_out, still_s=still, bias_turn=bias_turn, station=station,
            operator_name=operator, mass_id=mass_id, loop=loop, record_dir=record_dir,
            mcap=mcap, rerun=rerun, baud=baud, timeout_s=timeout, ant=ant,
        )
        raise typer.Exit(code)


def is_recording(source: str) -> bool:
    return Path(source).suffix.lower() in RECORDING_SUFFIXES


def run_static_command(source: str, mass_kg: float, *, write: bool = False,
                       write_fields: str = "both", db: str | None = None, yes: bool = False,
                       json_out: bool = False, still_s: float = 5.0,
                       bias_turn: bool | None = None, station: str | None = None,
                       operator_name: str | None = None, mass_id: str | None = None,
                       loop: bool = False, record_dir: Path | None = None,
                       mcap: Path | None = None, rerun: str | None = None, baud: int = 115200,
                       timeout_s: float = 60.0, ant: bool = False) -> int:
    """Parse, build, call, print. Returns the exit status or raises an error that has one."""
    from rich.console import Console

    from ..db import open_db
    from ..errors import DeviceError, ProcedureFailed
    from ..static import WRITE_FIELDS, ConsoleOperator, Station, StationConfig

    if not mass_kg > 0:
        raise UsageError(f"--mass must be positive, not {mass_kg:g}")
    if not still_s > 0:
        raise UsageError(f"--still must be positive, not {still_s:g}")
    if write_fields not in WRITE_FIELDS:
        raise UsageError(f"--write-fields must be one of {', '.join(WRITE_FIELDS)}")
    recording = is_recording(source)
    if not recording:
        from .options import check_baud, check_positive_baud

        (check_positive_baud if ant else check_baud)(baud)
    if recording and write:
        raise UsageError("--write needs a live unit, not a recording")
    if recording and loop:
        raise UsageError("--loop needs a live port, not a recording")
    if record_dir is not None and record_dir.exists() and not record_dir.is_dir():
        raise UsageError(f"--record-dir {record_dir}: not a directory")
    console = Console(stderr=json_out, highlight=False)
    errors = Console(stderr=True, highlight=False)
    config = StationConfig(mass_kg, still_s, bias_turn, write, write_fields, station,
                           operator_name, mass_id, timeout_s, record_dir)
    bench = Station(config, open_db(db), operator=ConsoleOperator(console, yes=yes),
                    warn=_warn)
    metadata = {"command": "static", "source": source, "mass_kg": mass_kg, "still_s": still_s,
                "station": config.station, "operator": config.operator, "mass_id": mass_id}
    sinks = []
    if mcap is not None or rerun is not None:
        from ..sinks.recording import make_recording_sinks

        sinks = make_recording_sinks(str(mcap) if mcap is not None else None, rerun, metadata)

    if recording:
        from ..dispatch import Dispatcher

        dispatcher = Dispatcher(sinks) if sinks else None
        if dispatcher is not None:
            dispatcher.start(None)
        try:
            m = bench.measure_file(source, ant=ant, dispatcher=dispatcher)
        finally:
            if dispatcher is not None:
                dispatcher.stop()
    else:
        from ..static import open_live_gateway

        gateway = open_live_gateway(source, baud, sinks, ant, timeout_s)
        try:
            if loop:
                return _loop(bench, gateway, console, errors, json_out)
            m = bench.measure_live(gateway)
        finally:
            gateway.stop()

    if json_out:
        import json

        print(json.dumps(m.to_json()))
    else:
        print_result(console, m.result, m.info)
    if m.write_error:
        raise DeviceError(f"the result was not written: {m.write_error}")
    if not m.result.passed:
        raise ProcedureFailed("the static procedure failed: " + "; ".join(m.result.failures))
    return 0


def _warn(text: str) -> None:
    """A warning on one line of stderr (a station's log keeps whole lines)."""
    import sys

    print(f"pedalcal: warning: {text}", file=sys.stderr, flush=True)


def _loop(bench, gateway, console, errors, json_out: bool) -> int:
    """Unit after unit until Ctrl-C (or SIGTERM): one line per unit, a summary, exit 130."""
    import json

    from ..monitor import on_signals
    from ..static import LoopSummary, describe

    summary = LoopSummary()

    def on_unit(m) -> None:
        if json_out:
            print(json.dumps(m.to_json()), flush=True)
        else:
            console.print(describe(m), markup=False, highlight=False)

    def terminate(*_):
        raise KeyboardInterrupt

    try:
        with on_signals(terminate):
            errors.print(f"station {bench.config.station}: unit after unit on {gateway.url}; "
                         "Ctrl-C ends", markup=False)
            bench.loop(gateway, on_unit, summary=summary)
    except KeyboardInterrupt:
        pass
    (errors if json_out else console).print(f"interrupted: {summary.text()}", markup=False)
    return 130


def print_result(console, result, info) -> None:
    """The result and its checks as a rich table."""
    from rich.table import Table

    from ..db import format_serial

    who = f"unit {format_serial(result.serial)}" + (f" ({info.model}, firmware {info.firmware})"
                                                    if info is not None else "")

    def pm(value, sigma):
        return f"{value:.4f}°" + (f" ± {sigma:.4f}°" if sigma is not None else "")

    table = Table(title=f"Hung-mass result, {who}", show_header=True)
    table.add_column("check")
    table.add_column("value", justify="right")
    table.add_column("limit", justify="right")
    table.add_column("")
    for name, c in result.checks.items():
        table.add_row(name, f"{c.value:.4g}", f"{c.limit:.4g}",
                      "[green]ok[/green]" if c.passed else "[bold red]FAILED[/bold red]")
    console.print(f"α_true  {pm(result.alpha_true_deg, result.alpha_true_sigma_deg)}")
    console.print(f"β       {pm(result.beta_deg, result.beta_sigma_deg)}")
    console.print(f"mass    {result.measured_mass_kg:.3f} kg measured, {result.mass_kg:g} kg "
                  f"declared; averaged {result.still_s:.1f} s; bias step "
                  f"{'done' if result.bias_step else 'not done'}")
    console.print(table)
    for w in result.warnings:
        console.print(f"warning: {w}", style="yellow")
    if result.passed:
        console.print("[bold green]PASSED[/bold green]" + (", written to the unit"
                                                          if result.written else ""))
    else:
        for text in result.failures:
            console.print(f"[red]✗[/red] {text}")
        console.print("[bold red]FAILED[/bold red]")
