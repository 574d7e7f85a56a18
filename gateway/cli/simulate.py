"""`pedalcal simulate ride|static`: the fake meter on a new pseudo-terminal, or a recording."""

from __future__ import annotations

import sys
import threading
from pathlib import Path
from typing import Annotated

import typer

from ..errors import OutputError, UsageError

PtyOpt = Annotated[bool, typer.Option(
    "--pty", help="Serve the fake meter on a new pseudo-terminal; its path goes to stdout.")]
OutOpt = Annotated[Path | None, typer.Option(
    "--out", help="Write a recording: FILE.bin (raw capture) or FILE.csv (interchange table).")]
AntOpt = Annotated[bool, typer.Option(
    "--ant", help="Behind a fake ANT USB stick (the unit's bytes in the burst tunnel).")]
SpeedOpt = Annotated[float, typer.Option("--speed", help="Simulated seconds per real second.")]
DurationOpt = Annotated[float | None, typer.Option(
    "--duration", help="Simulated seconds (default: the profile or scenario; with --pty, "
    "until Ctrl-C).")]
AlphaOpt = Annotated[float | None, typer.Option(
    "--alpha", help="True installation angle α, degrees (also stored in the unit).")]
BetaOpt = Annotated[float | None, typer.Option("--beta", help="True IMU angle β, degrees.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the noise, bends and errors.")]
ErrorsOpt = Annotated[bool, typer.Option(
    "--sensor-errors", help="Give the unit realistic sensor errors drawn from --seed "
    "(accelerometer and gyro bias, gauge zeros, clock ppm, vibration).")]
FlashOpt = Annotated[Path | None, typer.Option(
    "--flash", help="Fake flash JSON file: the unit's stored calibration survives restarts.")]
CrankOpt = Annotated[float, typer.Option("--crank-length", help="Crank length R, mm.")]
OffsetOpt = Annotated[float, typer.Option("--imu-offset", help="IMU offset r, mm.")]
StoredOpt = Annotated[float | None, typer.Option(
    "--stored-alpha", help="The α the unit has in flash, if not the true one (a unit "
    "calibrated wrong, or moved since), degrees.")]


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
    sim = typer.Typer(name="simulate", no_args_is_help=True,
                      help="The fake meter: serve it on a new pseudo-terminal or write a "
                      "recording.")
    sim.command("ride")(ride)
    sim.command("static")(static)
    app.add_typer(sim, name="simulate")


def ride(
    pty: PtyOpt = False, out: OutOpt = None, ant: AntOpt = False, speed: SpeedOpt = 1.0,
    duration: DurationOpt = None, alpha: AlphaOpt = None, beta: BetaOpt = None,
    seed: SeedOpt = 0,
    profile: Annotated[Path | None, typer.Option(
        "--profile", help="Ride CSV (t_s,power_w,cadence_rpm[,speed_mps,grade_pct]); "
        "default: a real road ride.")] = None,
    start: Annotated[float, typer.Option(
        "--start", help="Start this many seconds into the profile.")] = 0.0,
    no_lean: Annotated[bool, typer.Option("--no-lean", help="No bends, no rocking.")] = False,
    sensor_errors: ErrorsOpt = False, flash: FlashOpt = None, stored_alpha: StoredOpt = None,
    crank_length: CrankOpt = 175.0, imu_offset: OffsetOpt = 10.0,
    road: Annotated[str | None, typer.Option(
        "--road", help="Road surface: smooth, rough, gravel or cobbles (its vibration replaces "
        "the unit's own frame resonance).")] = None,
    pedals: Annotated[int, typer.Option(
        "--pedals", help="1, or 2: one rider with a unit in each pedal (left and right, "
        "each with its own α, β, sensor errors and serial), on two pseudo-terminals or "
        "in NAME.left.EXT and NAME.right.EXT.")] = 1,
    balance: Annotated[float, typer.Option(
        "--balance", help="With --pedals 2: the left leg's share of the power, percent.")] = 50.0,
    drill: Annotated[str | None, typer.Option(
        "--drill", help="With --pedals 2: a one-leg drill, LEG:START_S:DURATION_S "
        "(e.g. left:60:30).")] = None,
) -> None:
    """A rider on a real or given ride profile."""
    from pedalcal.replay.physics import RideSource
    from pedalcal.replay.profiles import default_profile_path, load_profile

    _check(pty, out, speed, duration)
    prof = load_profile(profile if profile is not None else default_profile_path())
    if start:
        prof = prof.window(start)
    if pedals == 2:
        if ant or flash is not None or stored_alpha is not None:
            raise UsageError("--pedals 2 serves two device-link units: no --ant, --flash or "
                             "--stored-alpha")
        _run_pair(prof, _balance(balance, drill), pty, out, speed,
                  duration if duration is not None else (None if pty else prof.duration_s),
                  seed, road, not no_lean, alpha, beta, crank_length, imu_offset)
        return
    if pedals != 1:
        raise UsageError(f"--pedals {pedals}: 1 or 2")
    if balance != 50.0 or drill is not None:
        raise UsageError("--balance and --drill go with --pedals 2")
    unit = _unit(alpha, beta, seed, sensor_errors, crank_length, imu_offset)
    source = RideSource(prof, seed=seed, lean=not no_lean, road=road)
    _run(unit, source, prof, pty, out, ant, speed,
         duration if duration is not None else (None if pty else prof.duration_s), seed, flash,
         stored_alpha)


def static(
    pty: PtyOpt = False, out: OutOpt = None, ant: AntOpt = False, speed: SpeedOpt = 1.0,
    duration: DurationOpt = None, alpha: AlphaOpt = None, beta: BetaOpt = None,
    seed: SeedOpt = 0,
    mass: Annotated[float, typer.Option("--mass", help="Mass hung on the spindle, kg.")] = 5.0,
    scenario: Annotated[str, typer.Option(
        "--scenario", help="standard (unloaded, hand turn, handled, still), still, "
        "never_settles, moving, unloaded.")] = "standard",
    settle_offset: Annotated[float, typer.Option(
        "--settle-offset", help="Where the crank comes to rest from the exact bottom, "
        "degrees.")] = 0.0,
    sensor_errors: ErrorsOpt = False, flash: FlashOpt = None, stored_alpha: StoredOpt = None,
    crank_length: CrankOpt = 175.0, imu_offset: OffsetOpt = 10.0,
) -> None:
    """The hung-mass procedure: crank at the bottom, a known mass on the spindle."""
    from pedalcal.replay.physics import StaticScenario
    from pedalcal.replay.profiles import synthetic_profile

    _check(pty, out, speed, duration)
    if not mass > 0:
        raise UsageError(f"--mass {mass}: must be more than 0 kg")
    source = StaticScenario(mass, scenario, settle_offset_deg=settle_offset)
    unit = _unit(alpha, beta, seed, sensor_errors, crank_length, imu_offset)
    length = duration if duration is not None else (None if pty else source.scheduled_s)
    still = synthetic_profile([("stop", max(60.0, length or 3600.0))], jitter=False)
    _run(unit, source, still, pty, out, ant, speed, length, seed, flash, stored_alpha)


# --- helpers -------------------------------------------------------------------------


def _check(pty: bool, out: Path | None, speed: float, duration: float | None) -> None:
    if pty == (out is not None):
        raise UsageError("give either --pty (serve the fake meter) or --out FILE (write it)")
    if not speed > 0:
        raise UsageError(f"--speed {speed}: must be more than 0")
    if duration is not None and not duration > 0:
        raise UsageError(f"--duration {duration}: must be more than 0 seconds")
    if out is not None:
        from ..io import suffixes

        if out.suffix.lower() not in suffixes("write"):  # exit 2 before any work
            raise UsageError(f"--out {out}: the extension must be one of "
                             f"{', '.join(suffixes('write'))}")


def _unit(alpha, beta, seed, sensor_errors, crank_length, imu_offset):
    import numpy as np

    from pedalcal.replay.physics import UnitParams

    fields = {"crank_length_mm": crank_length, "imu_offset_mm": imu_offset}
    if alpha is not None:
        fields["alpha_deg"] = alpha
    if beta is not None:
        fields["beta_deg"] = beta
    if not 50.0 <= crank_length <= 300.0:
        raise UsageError(f"--crank-length {crank_length}: expected 50 to 300 mm")
    if not 0.0 <= imu_offset <= 600.0:
        raise UsageError(f"--imu-offset {imu_offset}: expected 0 to 600 mm")
    if sensor_errors:
        if alpha is None:
            fields["alpha_deg"] = UnitParams.alpha_deg
        if beta is None:
            fields["beta_deg"] = UnitParams.beta_deg
        return UnitParams.random(np.random.default_rng(seed), **fields)
    return UnitParams(**fields)


def _run(unit, source, track, pty, out, ant, speed, duration_s, seed, flash,
         stored_alpha=None) -> None:
    from dataclasses import replace

    from pedalcal.replay.meter import FakeMeter, factory_calibration

    cal = factory_calibration(unit)
    if stored_alpha is not None:
        if not -180.0 < stored_alpha <= 180.0:
            raise UsageError(f"--stored-alpha {stored_alpha}: expected (-180, 180] degrees")
        cal = replace(cal, alpha_100udeg=round(stored_alpha * 1e4))
    meter = FakeMeter(unit, source, flash_path=flash, seed=seed, calibration=cal)
    if ant:
        _run_ant(meter, track, pty, speed, duration_s, seed)
    elif pty:
        _serve(meter, speed, duration_s)
    else:
        _write(meter, out, duration_s)


def _write(meter, out: Path, duration_s: float) -> None:
    from pedalcal.replay.meter import capture_bytes, write_capture

    try:
        if out.suffix.lower() == ".bin":
            n = write_capture(meter, duration_s, out)
            print(f"pedalcal simulate: {n} bytes, {duration_s:g} s to {out}", file=sys.stderr)
            return
    except OSError as exc:
        raise OutputError(f"cannot write {out}: {exc.strerror or exc}") from None
    from ..io.convert import write_capture_as

    data = capture_bytes(meter, duration_s)
    done = write_capture_as(data, out, {"command": "simulate", "duration_s": duration_s,
                                        "seed": meter.seed})
    print(f"pedalcal simulate: {done.rows} samples, {duration_s:g} s to {out}",
          file=sys.stderr)


def _balance(left_pct: float, drill: str | None):
    from pedalcal.replay.pair import BalancePlan, one_leg_drill

    if drill is None:
        return BalancePlan(left_pct)
    try:
        leg, start_s, length_s = drill.split(":")
        start, length = float(start_s), float(length_s)
    except ValueError:
        raise UsageError(f"--drill {drill}: expected LEG:START_S:DURATION_S, "
                         "e.g. left:60:30") from None
    if start < 0 or not length > 0:
        raise UsageError(f"--drill {drill}: the start is 0 s or more, the duration more than 0")
    return one_leg_drill(leg, start, length, left_pct=left_pct)


def _run_pair(prof, balance, pty, out, speed, duration_s, seed, road, lean, alpha, beta,
              crank_length, imu_offset) -> None:
    """Two fake pedals on one rider: served on two ptys, or written one file per side."""
    from pedalcal.replay.pair import PairServer, pair_meters, pair_units

    _unit(alpha, beta, seed, False, crank_length, imu_offset)  # the same range checks
    overrides = {"crank_length_mm": crank_length, "imu_offset_mm": imu_offset}
    if alpha is not None:
        overrides["alpha_deg"] = alpha
    if beta is not None:
        overrides["beta_deg"] = beta
    meters = pair_meters(pair_units(seed, **overrides), prof, balance, seed, lean=lean,
                         road=road)
    if pty:
        server = PairServer(meters, speed=speed, duration_s=duration_s)
        left, right = server.start()
        print(f"left {left}\nright {right}", flush=True)
        try:
            _until_stopped(server.wait)
        finally:
            server.stop()
        failed = [f"{side}: {srv.error}" for side, srv in zip(("left", "right"), server.servers,
                                                              strict=True) if srv.error]
        if failed:
            raise UsageError(f"the fake pedals failed: {'; '.join(failed)}")
        print(f"pedalcal simulate: served {meters[0].t_true_s:.1f} s to both pedals",
              file=sys.stderr)
        return
    from ..io.sides import side_paths

    for meter, path in zip(meters, side_paths(out).values(), strict=True):
        _write(meter, path, duration_s)


def _until_stopped(wait) -> None:
    """Call ``wait(timeout)`` until it returns True, Ctrl-C or SIGTERM."""
    from ..monitor import stop_on_signals

    with stop_on_signals(threading.Event()) as stop:
        while not stop.is_set() and not wait(0.2):
            pass


def _serve(meter, speed: float, duration_s: float | None) -> None:
    from pedalcal.replay.pty import PtyServer

    server = PtyServer(meter, speed=speed, duration_s=duration_s)
    print(server.start(), flush=True)
    try:
        _until_stopped(server.wait)
    finally:
        server.stop()
    if server.error is not None:
        raise UsageError(f"the fake meter failed: {server.error}")
    print(f"pedalcal simulate: served {meter.t_true_s:.1f} s, {server.bytes_sent} bytes",
          file=sys.stderr)


def _run_ant(meter, track, pty: bool, speed: float, duration_s: float | None, seed: int) -> None:
    try:
        from pedalcal.replay.fake_ant import FakeAntStick
    except ImportError:
        raise UsageError("--ant is not available yet: the fake ANT stick is not built") from None
    if not pty:
        raise UsageError("--ant works with --pty only (a fake ANT stick on a pseudo-terminal); "
                         "write a device-link recording without --ant")
    meter.boot()  # the unit is on before the stick finds it; the gateway asks for INFO
    stick = FakeAntStick(track, link=meter, speed=speed, seed=seed)
    print(stick.start(), flush=True)
    done = threading.Event()
    if duration_s is not None:
        timer = threading.Timer(duration_s / speed, done.set)
        timer.daemon = True
        timer.start()
    try:
        _until_stopped(done.wait)
    finally:
        stick.stop()
