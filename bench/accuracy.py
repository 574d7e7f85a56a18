"""Accuracy of the installation-angle estimators on many simulated rides, per road surface.

Rides: the four real profiles in shared/data/rides, several segments each
(random start), each segment simulated for 20 minutes of pedalling on each
road surface of :mod:`pedalcal.replay.road` (its level times a random 0.7–1.4:
roads vary) and read at 2, 5, 10 and 20 minutes of pedalling. Units drawn at
random: α over the whole circle, β within ±3°, R 165–175 mm, r 6–14 mm,
accelerometer bias up to ±50 mG per axis, accelerometer noise 1–4 mG, gyro
bias up to ±0.5 °/s and scale error up to ±1 %, gauge zero offsets up to
±0.5 kgf. Both methods get the true β, R and r (what the unit's CALIBRATION
holds). Beside each ride's robust σ: the noise floor (bench/_floor.py,
pedalcal.estimator.floor), the σ of an oracle that knows the true ω and noise.

Also the paper's method on its own setting: steady cadence blocks, no
sensor bias, no vibration, no bends; and the online estimator through a knock
on rough tarmac and on gravel.

Prints the tables, writes them into docs/accuracy.md (section "alpha") and
the plot docs/accuracy-roads.png (with matplotlib, ``pip install -e '.[bench]'``).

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

from _floor import ride_floor  # noqa: E402
from _report import DOCS, markdown_table, write_section  # noqa: E402

from pedalcal.estimator import (  # noqa: E402
    Geometry,
    NoUsableData,
    OnlineEstimator,
    RobustParams,
    estimate,
    online,
    wrap_deg,
)
from pedalcal.estimator.power import energy_error  # noqa: E402
from pedalcal.protocol import G_MPS2  # noqa: E402
from pedalcal.replay.physics import UnitParams, simulate_ride  # noqa: E402
from pedalcal.replay.profiles import (  # noqa: E402
    RIDES_DIR,
    RideProfile,
    load_profile,
    synthetic_profile,
)
from pedalcal.replay.road import ROADS, RoadSurface  # noqa: E402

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


def knock_rides(rng: np.random.Generator, n: int, road: RoadSurface, before_min: float = 10.0,
                after_min: float = 3.0) -> list[dict]:
    """The online estimator through a knock: α turns by ±2° after ``before_min`` of riding.

    The ride is simulated in two parts with the same sensor (the second with
    α ± 2°) and spliced; the road's level is times 0.7–1.4 as in the main
    table. The estimator sees the ride in chunks of 25 samples, four steps a
    second as the monitor feeds it.
    """
    rows = []
    profiles = [load_profile(p) for p in sorted(RIDES_DIR.glob("*.csv"))]
    for k in range(n):
        full = profiles[k % len(profiles)]
        t = full.t_s
        prof = segment(full, float(rng.uniform(0, 0.5 * t[-1])), (before_min + after_min) * 60 + 60)
        unit = random_unit(rng)
        ride_road = road.scaled(float(rng.uniform(0.7, 1.4)))
        step_deg = float(rng.choice([-2.0, 2.0]))
        seed = int(rng.integers(1 << 30))
        first = cut_at_riding(simulate_ride(unit, prof, seed=seed, road=ride_road).table,
                              before_min)
        t_knock = float(first["t_s"][-1])
        rest = segment(prof, t_knock, after_min * 60 + 30)
        second = simulate_ride(unit.with_(alpha_deg=unit.alpha_deg + step_deg), rest,
                               seed=seed + 1, road=ride_road).table
        second = cut_at_riding(second, after_min).copy()
        second["t_s"] += t_knock + 0.01
        table = np.concatenate([first, second])
        est = OnlineEstimator(Geometry(unit.beta_deg, unit.crank_length_mm, unit.imu_offset_mm))
        flagged, false_before, before = None, 0, None
        for i in range(0, len(table), 25):
            e = est.update(table[i:i + 25])
            if e.t_device_s <= t_knock:
                before = e
            if e.jump:
                if e.t_device_s <= t_knock:
                    false_before += 1
                elif flagged is None:
                    flagged = riding_s(table, t_knock, e.t_device_s)
        err_before = wrap_deg(before.alpha_deg - unit.alpha_deg) \
            if before is not None and before.alpha_deg is not None else math.nan
        rows.append({"flagged_s": flagged, "false_before": false_before,
                     "err_before": err_before, "sigma_before": before.sigma_deg,
                     "err_after": wrap_deg(e.alpha_deg - unit.alpha_deg - step_deg),
                     "sigma_after": e.sigma_deg})
    return rows


def riding_s(table: np.ndarray, t0_s: float, t1_s: float) -> float:
    """Seconds of pedalling (crank above PEDALLING_RPM) between two device times."""
    t = table["t_s"]
    dt = np.diff(t, prepend=t[0])
    m = (t > t0_s) & (t <= t1_s) & (np.abs(table["wz_dps"]) / 6.0 > PEDALLING_RPM)
    return float(np.sum(dt[m]))


def knock_row(name: str, knocks: list[dict]) -> list[object]:
    n = len(knocks)
    delays = [r["flagged_s"] for r in knocks if r["flagged_s"] is not None]
    before = np.abs([r["err_before"] for r in knocks])
    after = np.array([r["err_after"] for r in knocks])
    moved = np.abs(after - np.array([r["err_before"] for r in knocks]))
    sig = np.array([np.nan if r["sigma_after"] is None else r["sigma_after"] for r in knocks])
    return [name, n, f"{len(delays)} of {n}",
            f"{np.median(delays):.1f}" if delays else "—",
            f"{np.max(delays):.1f}" if delays else "—",
            sum(r["false_before"] for r in knocks),
            f"{np.median(before):.3f}", f"{before.max():.3f}",
            f"{np.median(np.abs(after)):.3f}", f"{np.abs(after).max():.3f}",
            f"{np.median(moved):.3f}", f"{moved.max():.3f}",
            f"{int(np.sum(np.abs(after) <= 0.2))} of {n}",
            f"{int(np.sum(moved <= 0.2))} of {n}", f"{np.nanmedian(sig):.3f}",
            f"{int(np.sum(np.abs(after) <= 2 * sig))} of {n}"]


KNOCK_HEADER = ["road", "knocks (±2°)", "flagged", "delay median (riding s)", "max",
                "false flags before", "\\|err\\| before: median °", "max °",
                "\\|err\\| 3 min after: median °", "max °",
                "\\|after − before\\|: median °", "max °", "after within 0.2°",
                "after within 0.2° of before", "median σ after °", "truth within ±2σ after"]


def expected_misses(results: dict) -> list[list[object]]:
    """How many rides beyond max(0.1°, 3 floor) an estimator with Gaussian errors would give.

    With this method's own σ per ride, and for one exactly at each ride's floor
    (σ = floor): the sum over rides of P(|N(0, σ)| > max(0.1°, 3 floor)).
    """
    out = []
    for name, res in results.items():
        errs = np.abs(np.array(res["err"][MINUTES[-1]], float))
        sig = np.array([np.nan if v is None else v for v in res["sigma"][MINUTES[-1]]], float)
        fl = np.array(res["floor"], float)
        ok = np.isfinite(errs) & np.isfinite(sig) & np.isfinite(fl)
        errs, sig, fl = errs[ok], sig[ok], fl[ok]
        lim = np.maximum(0.10, 3 * fl)
        tail_own = np.array([math.erfc(v / math.sqrt(2)) for v in lim / sig])
        tail_floor = np.array([math.erfc(v / math.sqrt(2)) for v in lim / fl])
        # the same one level down, where there are enough rides to see the tails' shape
        two_own = np.array([math.erfc(v / math.sqrt(2)) for v in 2 * fl / sig])
        out.append([name, errs.size, int(np.sum(3 * fl > 0.10)), int(np.sum(errs > lim)),
                    f"{tail_own.sum():.2f}", f"{tail_floor.sum():.2f}",
                    f"{100 * math.prod(1 - tail_floor):.0f} %",
                    f"{int(np.sum(errs > 2 * fl))} / {two_own.sum():.1f}"])
    return out


def riding_cuts(table: np.ndarray, minutes: tuple[float, ...]) -> list[int]:
    """Sample counts holding each of ``minutes`` of pedalling (as :func:`cut_at_riding`)."""
    t = table["t_s"]
    dt = np.diff(t, prepend=t[0])
    riding = np.cumsum((table["wz_dps"] > PEDALLING_RPM * 6) * dt)
    return [min(len(table), int(np.searchsorted(riding, m * 60.0)) + 1) for m in minutes]


def robust_at(table: np.ndarray, geo: Geometry, cuts: list[int],
              seen: list | None = None) -> list[tuple]:
    """(α, σ, jumps) of the robust method on each prefix ``table[:cut]``, in one pass.

    The online state after a prefix is the batch fit of that prefix (forgetting
    off), so this is ``estimate(table[:cut])`` for every cut at the cost of one.
    ``seen``, when given, gets the revolutions used and the last state.
    """
    p = RobustParams()
    state = online.initial_state(p)
    out, done = [], 0
    for cut in cuts:
        state, rows, _ = online.advance(state, table[done:cut], p)
        if seen is not None:
            seen.append(rows)
        done = cut
        st, _ = online.step(state, table[:0], geo, p)  # the branch rule, as estimate() does
        cur = online.current_alpha(st, geo)
        if cur is None or st.fit is None or st.fit.n < 3:
            out.append((math.nan, None, 0))
        else:
            sigma = cur[3] if math.isfinite(cur[3]) else None
            out.append((cur[0], sigma, len(st.jumps)))
    if seen is not None:
        seen.append(state)
    return out


def ride_diagnostics(sim, unit: UnitParams, n: int, seen: list) -> dict:
    """What a ride held, to explain a miss: cadence, stops, speed, shaking, saturation, bias."""
    state = seen[-1]
    rows = np.concatenate([r for r in seen[:-1] if r.size]) if len(seen) > 1 else np.zeros(0)
    tab = sim.table[:n]
    speed = np.asarray(sim.truth["speed_mps"][:n])
    cad = np.sqrt(rows["m2"]) * 60 / (2 * math.pi) if rows.size else np.zeros(1)
    fit = state.fit
    bias = complex(unit.accel_bias_g[0], unit.accel_bias_g[1])
    return {
        "cad": f"{cad.min():.0f}–{cad.max():.0f} (sd {cad.std():.0f})",
        "poses": int(state.still.count),
        "speed": f"{np.mean(speed[speed > 0.5]):.1f}" if np.any(speed > 0.5) else "0",
        "vib": f"{1000 * np.median(rows['vib_g']):.0f}" if rows.size else "—",
        "sat": f"{100 * np.mean(tab['flags'] != 0):.2f}",
        "revs": int(rows.size),
        "bias_err": f"{1000 * abs(fit.b - bias):.1f}" if fit is not None else "—",
    }


def energy_slope_pct_per_deg(table: np.ndarray, alpha_deg: float) -> float:
    """The recording's own energy error per degree of α (eq. 16), percent."""
    e = energy_error(table["fb1_kgf"] * G_MPS2, table["fb2_kgf"] * G_MPS2,
                     np.deg2rad(table["wz_dps"]), table["t_s"], alpha_deg, np.array([1.0]))
    return 100.0 * float(e[0])


def surface_rows(name: str, res: dict) -> list[list[object]]:
    rows = []
    for minutes in MINUTES:
        errs = np.abs(np.array(res["err"][minutes], dtype=float))
        sig = np.array([np.nan if v is None else v for v in res["sigma"][minutes]], float)
        ok = np.isfinite(errs) & np.isfinite(sig)
        a, s = errs[ok], sig[ok]
        cover = np.mean(a <= 2 * s) if a.size else math.nan
        row = [name, minutes, len(errs), int(ok.sum()), f"{np.median(a):.3f}",
               f"{np.percentile(a, 95):.3f}", f"{a.max():.3f}", f"{100 * cover:.0f} %",
               f"{np.median(s):.3f}"]
        if minutes == MINUTES[-1]:
            fl = np.array(res["floor"], float)[ok]
            ratio = s / fl
            row += [f"{np.median(fl):.3f}", f"{np.median(ratio):.2f}", f"{ratio.max():.2f}",
                    f"{int(np.sum(ratio <= 1.5))} of {ratio.size}",
                    f"{int(np.sum(a <= np.maximum(0.10, 3 * fl)))} of {a.size}"]
        else:
            row += ["—"] * 5
        rows.append(row)
    return rows


def miss_rows(results: dict) -> list[list[object]]:
    """The rides that miss a target at 20 minutes, with what they held (to find the cause)."""
    out = []
    for name, res in results.items():
        errs = np.abs(np.array(res["err"][MINUTES[-1]], float))
        sig = np.array([np.nan if v is None else v for v in res["sigma"][MINUTES[-1]]], float)
        fl = np.array(res["floor"], float)
        for e, s, f, d in zip(errs, sig, fl, res["diag"], strict=True):
            why = []
            if not e <= 2 * s:
                why.append("outside ±2σ")
            if not e <= max(0.10, 3 * f):
                why.append("> 3 floor")
            if not s <= 1.5 * f:
                why.append("σ > 1.5 floor")
            if why:
                out.append([name, d["ride"], f"{e:.3f}", f"{s:.3f}", f"{f:.3f}", f"{e / s:.1f}",
                            f"{e / f:.1f}", f"{s / f:.2f}", d["cad"], d["poses"], d["speed"],
                            d["vib"], d["sat"], d["revs"], d["bias_err"], ", ".join(why)])
    return out


MISS_HEADER = ["road", "ride", "\\|err\\| °", "σ °", "floor °", "\\|err\\|/σ", "\\|err\\|/floor",
               "σ/floor", "cadence rpm", "still poses", "speed m/s", "shaking mG", "saturated %",
               "revolutions", "bias error mG", "misses"]


def plot(results: dict, path: Path) -> Path | None:
    """Error and σ against riding time, one panel per surface (PNG), or None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:
        print("matplotlib is not installed: no plot (pip install -e '.[bench]')", file=sys.stderr)
        return None
    fig, axes = plt.subplots(1, len(results), figsize=(3.2 * len(results), 3.2), sharey=True)
    for ax, (name, res) in zip(np.atleast_1d(axes), results.items(), strict=True):
        med, p95, sig = [], [], []
        for m in MINUTES:
            e = np.abs(np.array(res["err"][m], float))
            s = np.array([np.nan if v is None else v for v in res["sigma"][m]], float)
            med.append(np.nanmedian(e))
            p95.append(np.nanpercentile(e, 95))
            sig.append(np.nanmedian(s))
        ax.loglog(MINUTES, p95, "o-", color="tab:red", label="95th pct |error|")
        ax.loglog(MINUTES, med, "o-", color="tab:orange", label="median |error|")
        ax.loglog(MINUTES, sig, "s--", color="tab:blue", label="median σ")
        ax.loglog([MINUTES[-1]], [np.median(res["floor"])], "k*", ms=10,
                  label="median floor (20 min)")
        ax.set_title(name)
        ax.set_xlabel("riding minutes")
        ax.set_xticks(MINUTES, [str(m) for m in MINUTES])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # no 3×10⁰ between
        ax.grid(True, which="both", alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("α, degrees")
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a few rides only")
    ap.add_argument("--seeds", type=int, default=None, help="units per segment")
    ap.add_argument("--segments", type=int, default=None, help="segments per profile")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--seed", type=int, default=20261213,
                    help="another draw of segments, units and noise (the docs use the default)")
    args = ap.parse_args(argv)
    n_seg = args.segments or (1 if args.quick else 4)
    n_seed = args.seeds or (1 if args.quick else 6)
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    profiles = [load_profile(p) for p in sorted(RIDES_DIR.glob("*.csv"))]

    results: dict[str, dict] = {}
    paper_res: dict[tuple[str, str, float], tuple[list, list]] = {}
    false_jumps = 0
    estimates = 0
    energy: dict[str, list[tuple[float, float]]] = {}
    for name, surface in ROADS.items():
        res = {"err": {m: [] for m in MINUTES}, "sigma": {m: [] for m in MINUTES}, "floor": [],
               "diag": []}
        for full in profiles:
            riding_total = float(np.sum((full.cadence_rpm > PEDALLING_RPM)
                                        * np.diff(full.t_s, append=full.t_s[-1])))
            for _ in range(n_seg):
                # a start that leaves 20 minutes of pedalling after it
                t = full.t_s
                dt = np.diff(t, append=t[-1])
                riding_after = riding_total - np.cumsum((full.cadence_rpm > PEDALLING_RPM) * dt)
                latest = t[max(0, int(np.searchsorted(-riding_after, -MINUTES[-1] * 60.0)) - 1)]
                prof = segment(full, float(rng.uniform(0, max(latest, 1.0))),
                               MINUTES[-1] * 60.0 + 30)
                for _ in range(n_seed):
                    unit = random_unit(rng)
                    road = surface.scaled(float(rng.uniform(0.7, 1.4)))
                    sim = simulate_ride(unit, prof, seed=int(rng.integers(1 << 30)), road=road)
                    geo = Geometry(unit.beta_deg, unit.crank_length_mm, unit.imu_offset_mm)
                    cuts = riding_cuts(sim.table, MINUTES)
                    seen: list = []
                    for minutes, (alpha, sigma, jumps) in zip(
                            MINUTES, robust_at(sim.table, geo, cuts, seen), strict=True):
                        res["err"][minutes].append(wrap_deg(alpha - unit.alpha_deg)
                                                   if math.isfinite(alpha) else math.nan)
                        res["sigma"][minutes].append(sigma)
                        false_jumps += int(jumps > 0)
                        estimates += 1
                    try:
                        _, floor_alpha = ride_floor(sim, road, cuts[-1])
                    except NoUsableData:
                        floor_alpha = math.nan
                    res["floor"].append(floor_alpha)
                    res["diag"].append({"ride": prof.name, **ride_diagnostics(
                        sim, unit, cuts[-1], seen)})
                    part = sim.table[:cuts[-1]]
                    slope = energy_slope_pct_per_deg(part, unit.alpha_deg)
                    energy.setdefault(name, []).append((slope, res["err"][MINUTES[-1]][-1]))
                    if name == "smooth":
                        e, s = evaluate(part, unit, "paper")
                        key = ("paper", "real rides, smooth tarmac", MINUTES[-1])
                        paper_res.setdefault(key, ([], []))
                        paper_res[key][0].append(e)
                        paper_res[key][1].append(s)
        results[name] = res
        print(f"  {name}: done ({time.perf_counter() - start:.0f} s)", file=sys.stderr)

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
                paper_res.setdefault(key, ([], []))
                paper_res[key][0].append(e)
                paper_res[key][1].append(s)

    knock_md_rows = []
    n_knock = 2 if args.quick else 24
    for name, surface in ROADS.items():
        knock_md_rows.append(knock_row(name, knock_rides(rng, n_knock, surface)))
        print(f"  knocks on {name}: done ({time.perf_counter() - start:.0f} s)", file=sys.stderr)
    knock_md = markdown_table(KNOCK_HEADER, knock_md_rows)

    header = ["road", "riding min", "rides", "estimated", "median \\|err\\| °",
              "p95 \\|err\\| °", "max \\|err\\| °", "truth within ±2σ", "median σ °",
              "median floor °", "σ/floor median", "σ/floor max", "σ ≤ 1.5 floor",
              "\\|err\\| ≤ max(0.1°, 3 floor)"]
    rows = []
    for name, res in results.items():
        rows += surface_rows(name, res)
    table = markdown_table(header, rows)
    misses = miss_rows(results)
    miss_md = markdown_table(MISS_HEADER, misses) if misses else "None."
    expect_md = markdown_table(
        ["road", "rides", "rides with 3 floor > 0.1°", "beyond max(0.1°, 3 floor)",
         "expected, Gaussian with the method's σ", "expected at the floor (σ = floor)",
         "chance that one at the floor misses none",
         "beyond 2 floor: seen / expected with the method's σ"], expected_misses(results))

    e_rows = []
    for name, pairs in energy.items():
        sl = np.array([p[0] for p in pairs])
        ee = np.abs(np.array([p[0] * p[1] for p in pairs]))
        ee = ee[np.isfinite(ee)]
        e_rows.append([name, f"{np.median(np.abs(sl)):.2f}",
                       f"{np.percentile(np.abs(sl), 95):.2f}", f"{np.median(ee):.4f}",
                       f"{np.percentile(ee, 95):.4f}", f"{ee.max():.4f}"])
    energy_md = markdown_table(
        ["road", "\\|slope\\| median %/°", "\\|slope\\| p95 %/°",
         "energy error median %", "p95 %", "max %"], e_rows)

    p_header = ["method", "setting", "riding min", "rides", "estimated", "median \\|err\\| °",
                "p95 \\|err\\| °", "max \\|err\\| °", "truth within ±2σ", "median σ °"]
    p_rows = []
    for (method, setting, minutes), (errs, sigmas) in sorted(paper_res.items()):
        row = summarise(method, minutes, errs, sigmas)
        p_rows.append([row[0], setting] + row[1:])
    p_table = markdown_table(p_header, p_rows)

    png = plot(results, DOCS / "accuracy-roads.png") if not args.no_write else None
    took = time.perf_counter() - start
    n_rides = len(profiles) * n_seg * n_seed
    md = (f"Installation angle α on each road surface: |estimate − truth| of the robust method "
          f"over {n_rides} simulated real-profile rides per surface (4 profiles × {n_seg} "
          f"segments × {n_seed} units), read at 2, 5, 10 and 20 minutes of pedalling. Every "
          "sensor error drawn within the ranges above; the surface's level times a random "
          "0.7–1.4 per ride. σ is the method's own standard deviation (from the fit's "
          "residuals). The floor is each ride's oracle σ at 20 minutes "
          "(`pedalcal.estimator.floor`: the same model fitted with the true ω, the true noise "
          "and its weights, within-revolution ω̇ and still seconds included).\n\n"
          f"{table}\n\n"
          + ("![error and σ against riding time](accuracy-roads.png)\n\n" if png else "")
          + "The rides that miss a target at 20 minutes, and what they held: cadence of the "
          "revolutions used (range, standard deviation), still poses (resting crank angles "
          "the sphere saw), mean speed, the median high-frequency shaking of a revolution "
          "(rms second difference), samples flagged saturated, revolutions used, and how far "
          "the fitted accelerometer bias is from the truth.\n\n"
          f"{miss_md}\n\n"
          + "Targets after 20 minutes: truth within ±2σ in ≥ 90 % of rides; σ ≤ 1.5 × floor "
          "on every ride; |error| ≤ max(0.10°, 3 × floor) on every ride. Changes of α flagged "
          f"on these rides, none of which has a knock: {false_jumps} of {estimates} estimates."
          "\n\nThe last target is statistical: an estimator whose σ is the floor exceeds "
          "3 × floor with probability 0.27 % per ride (Gaussian errors), one above the floor "
          "more often. Observed against expected, at 20 minutes:\n\n"
          f"{expect_md}"
          "\n\nWhat an α error costs in energy, with each recording's own sensitivity "
          "(`pedalcal estimate --energy-sensitivity`: the slope of eq. 16 at the true α, "
          "∫F_N·ω / ∫F_T·ω per radian), at 20 minutes: energy error = slope × α error.\n\n"
          f"{energy_md}\n\n"
          "The paper's method on the same smooth-tarmac rides (20 min) and both methods in "
          "the paper's own setting (steady blocks, no bias, no vibration, no bends). The "
          "paper's method is run as written: every window with selected samples counts "
          "equally, and nothing models bias, bends or the bike's acceleration.\n\n"
          f"{p_table}\n\n"
          "The online estimator through a knock (real-profile rides on every surface, the "
          "level times 0.7–1.4, all sensor errors; 10 minutes of riding, then α turned by "
          "±2°, then 3 minutes of riding; four steps a second as in the monitor). Target: "
          "back within 0.2° after at most 3 minutes, the jump flagged, no false flag. "
          "*before*: the error just before the knock; *after − before*: how much the "
          "error changed across the knock (the bias error, and with it the part of α's "
          "error it causes, is the same on both sides: a knock turns the pedal body, and the "
          "bias lives in the IMU's axes).\n\n"
          f"{knock_md}\n\n"
          f"`bench/accuracy.py{' --quick' if args.quick else ''}`, {took:.0f} s.")
    print(table)
    print(miss_md)
    print(expect_md)
    print(energy_md)
    print(p_table)
    print(knock_md)
    if not args.no_write:
        print("wrote", write_section("accuracy.md", "alpha", md), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
