"""Accuracy of the installation-angle estimators on many simulated rides.

Rides: the four real profiles in shared/data/rides, several segments each
(random start), each segment simulated for 20 minutes of pedalling and cut
at 2, 5, 10 and 20 minutes of pedalling. Units drawn at random: α over the
whole circle, β within ±3°, R 165–175 mm, r 6–14 mm, accelerometer bias up
to ±50 mG per axis, gyro bias up to ±0.5 °/s and scale error up to ±1 %,
road vibration up to 0.1 G rms, gauge zero offsets up to ±0.5 kgf. Both
methods get the true β, R and r (what the unit's CALIBRATION holds).

Also the paper's method on its own setting: steady cadence blocks, no
sensor bias, no vibration, no bends.

Prints a table and writes it into docs/accuracy.md, section "alpha".

    .venv/bin/python bench/accuracy.py [--quick] [--seeds N] [--segments N]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import markdown_table, write_section  # noqa: E402

from pedalcal.estimator import (  # noqa: E402
    Geometry,
    NoUsableData,
    OnlineEstimator,
    estimate,
    wrap_deg,
)
from pedalcal.replay.physics import UnitParams, simulate_ride  # noqa: E402
from pedalcal.replay.profiles import (  # noqa: E402
    RIDES_DIR,
    RideProfile,
    load_profile,
    synthetic_profile,
)

MINUTES = (2, 5, 10, 20)
PEDALLING_RPM = 30.0


def random_unit(rng: np.random.Generator) -> UnitParams:
    """A unit with every sensor error within the issue's ranges."""
    return UnitParams.random(
        rng,
        beta_deg=float(rng.uniform(-3, 3)),
        crank_length_mm=float(rng.uniform(165, 175)),
        imu_offset_mm=float(rng.uniform(6, 14)),
        gyro_bias_dps=tuple(float(v) for v in rng.uniform(-0.5, 0.5, 3)),
        gyro_scale=float(rng.uniform(0.99, 1.01)),
        gauge_zero_kgf=tuple(float(v) for v in rng.uniform(-0.5, 0.5, 2)),
        vibration_g_rms=float(rng.uniform(0.0, 0.1)),
    )


def segment(profile: RideProfile, t0_s: float, riding_s: float) -> RideProfile:
    """The part of ``profile`` from ``t0_s`` holding ``riding_s`` of pedalling."""
    t = profile.t_s
    i0 = int(np.searchsorted(t, t0_s))
    dt = np.diff(t[i0:], append=t[-1])
    riding = np.cumsum((profile.cadence_rpm[i0:] > PEDALLING_RPM) * dt)
    i1 = min(len(t), i0 + int(np.searchsorted(riding, riding_s)) + 2)
    sl = slice(i0, i1)
    return RideProfile(t[sl] - t[i0], profile.cadence_rpm[sl], profile.power_w[sl],
                       profile.speed_mps[sl], profile.grade_pct[sl], profile.standing[sl],
                       name=f"{profile.name}@{t0_s:.0f}")


def cut_at_riding(table: np.ndarray, minutes: float) -> np.ndarray:
    """The prefix of a recording holding ``minutes`` of pedalling (gyro z above 30 rpm)."""
    t = table["t_s"]
    dt = np.diff(t, prepend=t[0])
    riding = np.cumsum((table["wz_dps"] > PEDALLING_RPM * 6) * dt)
    n = int(np.searchsorted(riding, minutes * 60.0)) + 1
    return table[:n]


FALSE_JUMPS: dict[str, int] = {}


def evaluate(table: np.ndarray, unit: UnitParams, method: str) -> tuple[float, float | None]:
    geo = Geometry(unit.beta_deg, unit.crank_length_mm, unit.imu_offset_mm)
    try:
        res = estimate(table, geo, method=method)
    except NoUsableData:
        return math.nan, None
    if res.details.get("jumps"):  # no simulated ride here has a knock
        FALSE_JUMPS[method] = FALSE_JUMPS.get(method, 0) + 1
    return wrap_deg(res.alpha_deg - unit.alpha_deg), res.sigma_deg


def summarise(label: str, minutes: float, errs: list[float], sigmas: list[float | None]):
    e = np.array(errs, dtype=float)
    ok = np.isfinite(e)
    a = np.abs(e[ok])
    if not a.size:
        return [label, minutes, len(e), 0, "—", "—", "—", "—", "—"]
    s = np.array([np.nan if v is None else v for v in sigmas], dtype=float)[ok]
    with_sigma = np.isfinite(s)
    cover = np.mean(a[with_sigma] <= 2 * s[with_sigma]) if with_sigma.any() else math.nan
    return [label, minutes, len(e), int(ok.sum()), f"{np.median(a):.3f}",
            f"{np.percentile(a, 95):.3f}", f"{a.max():.3f}",
            "—" if not with_sigma.any() else f"{100 * cover:.0f} % of {int(with_sigma.sum())}",
            "—" if not with_sigma.any() else f"{np.median(s[with_sigma]):.3f}"]


def knock_rides(rng: np.random.Generator, n: int, before_min: float = 10.0,
                after_min: float = 3.0) -> list[list[object]]:
    """The online estimator through a knock: α turns by ±2° after ``before_min`` of riding.

    The ride is simulated in two parts with the same sensor (the second with
    α ± 2°) and spliced; the estimator sees it chunk by chunk like the live
    gateway (10 samples a step).
    """
    rows = []
    profiles = [load_profile(p) for p in sorted(RIDES_DIR.glob("*.csv"))]
    for k in range(n):
        full = profiles[k % len(profiles)]
        t = full.t_s
        prof = segment(full, float(rng.uniform(0, 0.5 * t[-1])), (before_min + after_min) * 60 + 60)
        unit = random_unit(rng)
        step_deg = float(rng.choice([-2.0, 2.0]))
        seed = int(rng.integers(1 << 30))
        first = cut_at_riding(simulate_ride(unit, prof, seed=seed).table, before_min)
        t_knock = float(first["t_s"][-1])
        rest = segment(prof, t_knock, after_min * 60 + 30)
        second = simulate_ride(unit.with_(alpha_deg=unit.alpha_deg + step_deg), rest,
                               seed=seed + 1).table
        second = cut_at_riding(second, after_min).copy()
        second["t_s"] += t_knock + 0.01
        table = np.concatenate([first, second])
        est = OnlineEstimator(Geometry(unit.beta_deg, unit.crank_length_mm, unit.imu_offset_mm))
        flagged, false_before = None, 0
        for i in range(0, len(table), 10):
            e = est.update(table[i:i + 10])
            if e.jump:
                if e.t_device_s <= t_knock:
                    false_before += 1
                elif flagged is None:
                    flagged = e.t_device_s - t_knock
        err_after = abs(wrap_deg(e.alpha_deg - unit.alpha_deg - step_deg))
        rows.append((flagged, false_before, err_after, e.sigma_deg))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few rides only")
    ap.add_argument("--seeds", type=int, default=None, help="units per segment")
    ap.add_argument("--segments", type=int, default=None, help="segments per profile")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)
    n_seg = args.segments or (1 if args.quick else 4)
    n_seed = args.seeds or (2 if args.quick else 6)
    rng = np.random.default_rng(20261213)
    start = time.perf_counter()

    results: dict[tuple[str, str, float], tuple[list, list]] = {}
    rides = 0
    for path in sorted(RIDES_DIR.glob("*.csv")):
        full = load_profile(path)
        riding_total = float(np.sum((full.cadence_rpm > PEDALLING_RPM)
                                    * np.diff(full.t_s, append=full.t_s[-1])))
        for _ in range(n_seg):
            # a start that leaves 20 minutes of pedalling after it
            t = full.t_s
            dt = np.diff(t, append=t[-1])
            riding_after = riding_total - np.cumsum((full.cadence_rpm > PEDALLING_RPM) * dt)
            latest = t[max(0, int(np.searchsorted(-riding_after, -MINUTES[-1] * 60.0)) - 1)]
            prof = segment(full, float(rng.uniform(0, max(latest, 1.0))), MINUTES[-1] * 60.0 + 30)
            for _ in range(n_seed):
                unit = random_unit(rng)
                sim = simulate_ride(unit, prof, seed=int(rng.integers(1 << 30)))
                rides += 1
                for minutes in MINUTES:
                    part = cut_at_riding(sim.table, minutes)
                    for method in ("robust", "paper"):
                        e, s = evaluate(part, unit, method)
                        key = (method, "real rides, all errors", minutes)
                        results.setdefault(key, ([], []))
                        results[key][0].append(e)
                        results[key][1].append(s)
        print(f"  {path.name}: done ({time.perf_counter() - start:.0f} s)", file=sys.stderr)

    # the paper's own setting: steady blocks, no bias, no vibration, no bends
    n_own = 3 if args.quick else 8
    for k in range(n_own):
        unit = UnitParams(alpha_deg=float(rng.uniform(-180, 180)),
                          beta_deg=float(rng.uniform(-3, 3)),
                          crank_length_mm=float(rng.uniform(165, 175)),
                          imu_offset_mm=float(rng.uniform(6, 14)))
        blocks = [("steady", 300, float(rng.uniform(70, 100)), float(rng.uniform(150, 300)))
                  for _ in range(8)]
        prof = synthetic_profile(blocks, seed=k, jitter=False)
        sim = simulate_ride(unit, prof, seed=k, lean=False)
        for minutes in (10, 20, 40):
            part = sim.table[: int(minutes * 60 * unit.rate_hz)]
            for method in ("paper", "robust"):
                e, s = evaluate(part, unit, method)
                key = (method, "paper's setting", minutes)
                results.setdefault(key, ([], []))
                results[key][0].append(e)
                results[key][1].append(s)

    n_knock = 4 if args.quick else 16
    knocks = knock_rides(rng, n_knock)
    delays = [r[0] for r in knocks if r[0] is not None]
    errs_after = np.array([r[2] for r in knocks])
    knock_md = markdown_table(
        ["knocks (±2°)", "flagged", "delay median s", "delay max s", "false flags before",
         "\\|err\\| 3 min after: median °", "max °", "within 0.2°"],
        [[n_knock, f"{len(delays)} of {n_knock}",
          f"{np.median(delays):.1f}" if delays else "—",
          f"{np.max(delays):.1f}" if delays else "—", sum(r[1] for r in knocks),
          f"{np.median(errs_after):.3f}", f"{errs_after.max():.3f}",
          f"{int(np.sum(errs_after <= 0.2))} of {n_knock}"]])

    header = ["method", "setting", "riding min", "rides", "estimated", "median \\|err\\| °",
              "p95 \\|err\\| °", "max \\|err\\| °", "truth within ±2σ", "median σ °"]
    rows = []
    for (method, setting, minutes), (errs, sigmas) in sorted(
            results.items(), key=lambda kv: (kv[0][1] != "real rides, all errors", kv[0][0],
                                             kv[0][2])):
        row = summarise(method, minutes, errs, sigmas)
        rows.append([row[0], setting] + row[1:])
    table = markdown_table(header, rows)
    took = time.perf_counter() - start
    md = (f"Installation angle α: |estimate − truth| over {rides} simulated real-profile rides "
          f"(4 profiles × {n_seg} segments × {n_seed} units) and {n_own} rides in the paper's "
          "own setting. Every sensor error drawn within the issue's ranges; `estimated` counts "
          "rides where the method gave an answer (the paper's selection often keeps nothing); "
          "σ is the method's own standard deviation (robust: from the fit's residuals; "
          "paper: spread of the window estimates / √windows). The paper's method is run as "
          "written: every window with selected samples counts equally, also one holding less "
          "than a revolution (where gravity does not cancel), and nothing models bias, bends or "
          "the bike's acceleration — hence its tails on real rides.\n\n"
          f"{table}\n\n"
          "Targets (robust): max |error| ≤ 0.05° after 20 min and ≤ 0.1° after 10 min; "
          "paper's method within 0.15° on its own setting. Changes of α flagged on these "
          f"rides, none of which has a knock: {FALSE_JUMPS.get('robust', 0)} of "
          f"{sum(len(v[0]) for k, v in results.items() if k[0] == 'robust')} estimates.\n\n"
          "The online estimator through a knock (real-profile rides, all sensor errors; "
          "10 minutes of riding, then α turned by ±2°, then 3 minutes of riding; chunks of "
          "10 samples as in the live gateway). Target: back within 0.2° after at most 3 "
          "minutes, the jump flagged.\n\n"
          f"{knock_md}\n\n"
          f"`bench/accuracy.py{' --quick' if args.quick else ''}`, {took:.0f} s.")
    print(table)
    print(knock_md)
    if not args.no_write:
        print("wrote", write_section("accuracy.md", "alpha", md), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
