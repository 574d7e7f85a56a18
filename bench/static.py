"""Accuracy of the hung-mass procedure: α_true and β against noise, mass, still time, bias.

Each row simulates the procedure on the fake meter's physics (``simulate_static``:
unloaded, a slow 8 s hand turn, the mass hung and left still) for many units
with random α, β and a random direction of accelerometer bias, then runs the
same analysis as ``pedalcal static`` on the last ``still`` seconds of the hang
(as the live procedure does). Errors are against the simulated truth.

Run: ``.venv/bin/python bench/static.py [--trials N]``; writes the table into
``docs/accuracy.md`` (section ``static``).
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

from pedalcal.estimator.static import analyse_static, wrap_deg  # noqa: E402
from pedalcal.replay.physics import StaticScenario, UnitParams, simulate_static  # noqa: E402

BASE = dict(mass_kg=5.0, still_s=5.0, bias_mg=20.0, gauge_noise_kgf=0.02,
            accel_noise_g=0.002, bias_step=True)
TARGET_DEG = 0.02


def trial(rng: np.random.Generator, seed: int, mass_kg: float, still_s: float, bias_mg: float,
          gauge_noise_kgf: float, accel_noise_g: float, bias_step: bool) -> tuple:
    """One simulated procedure; returns (α error, β error, σα, σβ, passed)."""
    phi = rng.uniform(0, 2 * math.pi)
    bias = (bias_mg * 1e-3 * math.cos(phi), bias_mg * 1e-3 * math.sin(phi),
            float(rng.uniform(-0.02, 0.02)))
    unit = UnitParams(
        alpha_deg=float(rng.uniform(-180, 180)), beta_deg=float(rng.uniform(-2, 2)),
        accel_bias_g=bias, accel_noise_g=accel_noise_g, gauge_noise_kgf=gauge_noise_kgf,
        gyro_bias_dps=tuple(float(v) for v in rng.uniform(-1, 1, 3)),
        gauge_zero_kgf=tuple(float(v) for v in rng.uniform(-3, 3, 2)),
    )
    hang_s = still_s + 3.0  # the swing dies out in the first couple of seconds
    phases = (("unloaded", 2.0), ("turning", 10.0), ("hanging_still", hang_s))
    scen = StaticScenario(mass_kg, phases, turn_period_s=8.0)
    # the firmware's ZERO_OFFSET has removed the gauge zeros, as in the live procedure
    table = simulate_static(unit, mass_kg, scen, seed=seed, zero_kgf=unit.gauge_zero_kgf).table
    n = int(round(still_s * unit.rate_hz))
    r = analyse_static(table, mass_kg, still_s, bias_turn=bias_step,
                       span=(len(table) - n, len(table)), held_s=still_s)
    return (wrap_deg(r.alpha_true_deg - unit.alpha_deg), wrap_deg(r.beta_deg - unit.beta_deg),
            r.alpha_true_sigma_deg, r.beta_sigma_deg, r.passed)


def row(trials: int, seed0: int, **cfg) -> list:
    rng = np.random.default_rng(seed0)
    res = np.array([trial(rng, seed0 * 1000 + i, **cfg) for i in range(trials)], dtype=float)
    ea, eb = np.abs(res[:, 0]), np.abs(res[:, 1])

    def rms(x):
        return float(np.sqrt(np.mean(x * x)))

    p95a, p95b = float(np.percentile(ea, 95)), float(np.percentile(eb, 95))
    stats = (rms(ea), rms(eb), p95a, p95b)
    return [
        f"{cfg['mass_kg']:g}", f"{cfg['still_s']:g}", f"{cfg['bias_mg']:g}",
        "yes" if cfg["bias_step"] else "no", f"{cfg['gauge_noise_kgf']:g}",
        f"{cfg['accel_noise_g'] * 1e3:g}",
        f"{rms(ea):.4f}", f"{p95a:.4f}", f"{np.mean(res[:, 2]):.4f}",
        f"{rms(eb):.4f}", f"{p95b:.4f}", f"{np.mean(res[:, 3]):.4f}",
        f"{100 * np.mean(res[:, 4]):.0f} %",
    ], stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=100, help="simulated units per row")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)

    configs = [dict(BASE)]
    for mass in (2.0, 10.0):
        configs.append({**BASE, "mass_kg": mass})
    for still in (2.0, 10.0):
        configs.append({**BASE, "still_s": still})
    for noise in (0.01, 0.05):
        configs.append({**BASE, "gauge_noise_kgf": noise})
    for noise in (0.001, 0.004):
        configs.append({**BASE, "accel_noise_g": noise})
    for bias in (0.0, 20.0, 50.0):
        configs.append({**BASE, "bias_mg": bias, "bias_step": False})
    configs.append({**BASE, "bias_mg": 50.0})

    t0 = time.perf_counter()
    rows, target = [], None
    for k, cfg in enumerate(configs):
        r, stats = row(args.trials, k + 1, **cfg)
        rows.append(r)
        if k == 0:
            target = stats
    elapsed = time.perf_counter() - t0
    header = ["mass kg", "still s", "bias mG", "bias step", "gauge noise kgf",
              "accel noise mG", "α rms °", "α p95 °", "mean σα °", "β rms °", "β p95 °",
              "mean σβ °", "passed"]
    rms_ok = target[0] <= TARGET_DEG and target[1] <= TARGET_DEG
    p95_ok = target[2] <= TARGET_DEG and target[3] <= TARGET_DEG
    md = "\n".join([
        "## Static hung-mass procedure (bench/static.py)",
        "",
        f"{args.trials} simulated units per row (random α, β, gyro bias, direction of the "
        "accelerometer bias; gauge zeros removed by ZERO_OFFSET), averaged over the last "
        "*still* seconds of the hang; errors against the simulated truth. Noise is per "
        "sample at 100 Hz. First row: the target case.",
        "",
        markdown_table(header, rows),
        "",
        f"Target: α_true and β within {TARGET_DEG}° with 5 kg, 5 s still and the bias step. "
        f"RMS error α {target[0]:.4f}°, β {target[1]:.4f}°: "
        f"{'met' if rms_ok else 'NOT met'}. 95th percentile α {target[2]:.4f}°, "
        f"β {target[3]:.4f}°: {'met' if p95_ok else 'NOT met'}.",
        "",
        "Why β is the harder one: β = (α_true + β) − α_true, so its error holds the gauge "
        "noise of α_true (0.02 kgf per sample on 5 kg over 500 samples ≈ 0.010°) plus the "
        "bias fit of the 8 s turn (2 mG per sample ≈ 0.007°) plus the accelerometer noise "
        "of the hang (≈ 0.005°), ≈ 0.013° in all, which the reported σβ matches. "
        "A 95 % bound of 0.02° on β needs quieter gauges, a heavier mass or a longer "
        "still time and turn. Without the bias step the bias goes straight into β "
        "(20 mG ≈ 1.1°, 50 mG ≈ 2.9° at worst) while σβ, which only sees scatter, "
        "cannot show it: the procedure warns when the step was skipped.",
        "",
        f"({len(configs) * args.trials} runs in {elapsed:.1f} s.)",
    ])
    print(md)
    if not args.no_write:
        print(f"\nwritten to {write_section('accuracy.md', 'static', md)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
