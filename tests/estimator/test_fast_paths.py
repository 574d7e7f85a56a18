"""The estimator's fast paths against the code they replaced, on the same data.

``estimate`` runs the online step once per revolution; to make it cheaper
(issue 13's speed target) the still poses' sphere is reduced to (b_x, b_y) once
per pose, a revolution's 3×3 is built from plain numbers and only quiet
seconds are summed. These tests keep the old paths (as they were) and ask for
the same numbers.
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from pedalcal.estimator import Geometry, OnlineEstimator, online, robust, wrap_deg
from pedalcal.estimator import revolutions as revs
from pedalcal.estimator.robust import Fit, Stats, solve_with_still
from pedalcal.estimator.still import (
    STILL_DTYPE,
    StillCarry,
    StillParams,
    StillStats,
    _join,
    _pose_row,
    still_blocks,
)
from pedalcal.replay.physics import UnitParams, simulate_ride
from pedalcal.replay.profiles import synthetic_profile

# ---- still_blocks as it was (one StillCarry and numpy sums per block) ----------------------

def _close_before(carry: StillCarry, p: StillParams, expected: float, t_now: float
           ) -> tuple[list, int, tuple | None, tuple | None]:
    """Finish the block in ``carry``: (released pose rows, run, held, pose)."""
    n, sx, sy, sz, qx, qy, qz = carry.sums
    out: list = []
    still = False
    block = None
    if carry.quiet and n >= max(3.0, 0.9 * expected):
        mean = np.array((sx, sy, sz)) / n
        var = np.maximum(np.array((qx, qy, qz)) / n - mean ** 2, 0.0) * n / (n - 1)
        still = bool(np.all(var < p.accel_std_max_g ** 2))
        block = (carry.t0_s + carry.block * p.block_s, *mean.tolist(), float(np.mean(var)), n)
    run, held, pose = carry.run, carry.held, carry.pose
    if not still:  # the run is over: its pose is complete
        return ([_pose_row(pose, t_now)] if pose is not None else []), 0, None, None
    # consecutive blocks only: a skipped slot ends the run
    if held is not None and round((block[0] - held[0]) / p.block_s) != 1:
        if pose is not None:
            out.append(_pose_row(pose, t_now))
        run, held, pose = 0, None, None
    run += 1
    # a block is released once the next one is still too (not the run's last second),
    # and only after the first settle_s of the run
    if held is not None and run - 1 > p.settle_s / p.block_s:
        rows, pose = _join(pose, held, t_now, p.pose_tol_g)
        out += rows
    return out, run, block, pose


def still_blocks_before(t_s: np.ndarray, a_g: np.ndarray, w_dps: np.ndarray, ok: np.ndarray,
                 carry: StillCarry | None = None, params: StillParams | None = None,
                 gap_s: float = 0.05, rate_hz: float | None = None
                 ) -> tuple[np.ndarray, StillCarry]:
    """The loop as it was before the quiet-block fast path."""
    p = params or StillParams()
    c = carry or StillCarry()
    t = np.asarray(t_s, float)
    if t.size == 0:
        return np.zeros(0, STILL_DTYPE), c
    if np.isnan(c.t0_s):
        c = StillCarry(t0_s=float(t[0]))
    a = np.asarray(a_g, float)
    dt = np.diff(t, prepend=c.last_t_s if not np.isnan(c.last_t_s) else t[0] - 1e-9)
    quiet = np.all(np.abs(np.asarray(w_dps, float)) < p.gyro_max_dps, axis=1) \
        & np.asarray(ok, bool) & (dt > 0) & (dt <= gap_s)
    if rate_hz is None:
        step = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.01
        rate_hz = 1.0 / step
    expected = p.block_s * rate_hz
    blk = np.floor((t - c.t0_s) / p.block_s + 1e-9).astype(np.int64)
    cuts = np.flatnonzero(np.diff(blk)) + 1
    starts = np.r_[0, cuts]
    ends = np.r_[cuts, t.size]
    out: list = []
    run, held, pose = c.run, c.held, c.pose
    cur = c
    for lo, hi in zip(starts.tolist(), ends.tolist(), strict=True):
        b = int(blk[lo])
        if b != cur.block:
            if cur.block >= 0:
                rows, run, held, pose = _close_before(replace(cur, run=run, held=held, pose=pose),
                                               p, expected, float(t[lo]))
                out += rows
            cur = StillCarry(c.t0_s, b, cur.last_t_s, (0.0,) * 7, True, run, held, pose)
        seg = a[lo:hi]
        s = cur.sums
        sums = (s[0] + (hi - lo), *np.add(s[1:4], seg.sum(0)).tolist(),
                *np.add(s[4:7], (seg * seg).sum(0)).tolist())
        cur = StillCarry(c.t0_s, b, float(t[hi - 1]), sums,
                         cur.quiet and bool(quiet[lo:hi].all()), run, held, pose)
    rows = np.array([tuple(r) for r in out], dtype=STILL_DTYPE) if out \
        else np.zeros(0, STILL_DTYPE)
    return rows, cur


# ---- the tests -----------------------------------------------------------------------------


@lru_cache(maxsize=2)
def ride_with_stops(seed: int, knock_deg: float = 0.0):
    """Ramps, stops at different crank angles, gravel; optionally α turned after 7 minutes."""
    prof = synthetic_profile([("ramp", 100, 60, 100, 150, 260), ("stop", 15),
                              ("ramp", 90, 95, 70, 240, 180), ("stop", 12),
                              ("steady", 100, 85, 220)], seed=seed)
    rng = np.random.default_rng(seed)
    unit = UnitParams(alpha_deg=float(rng.uniform(-180, 180)), beta_deg=0.7,
                      accel_bias_g=(0.03, -0.02, 0.01), gyro_bias_dps=(0.1, -0.2, 0.3),
                      gyro_scale=1.005, accel_noise_g=0.003)
    table = simulate_ride(unit, prof, seed=seed, road="gravel").table
    if knock_deg:
        rest = simulate_ride(unit.with_(alpha_deg=unit.alpha_deg + knock_deg), prof,
                             seed=seed + 1, road="gravel").table.copy()
        rest["t_s"] += table["t_s"][-1] + 0.01
        table = np.concatenate([table, rest])
    return unit, table


@pytest.mark.parametrize("chunk", [None, 23])
def test_still_blocks_as_before(chunk):
    _, tab = ride_with_stops(1)
    a3 = np.column_stack((tab["ax_g"], tab["ay_g"], tab["az_g"]))
    w3 = np.column_stack((tab["wx_dps"], tab["wy_dps"], tab["wz_dps"]))
    step = chunk or len(tab)
    outs = []
    for fn, cols in ((still_blocks_before, False), (still_blocks, False), (still_blocks, True)):
        carry, rows = None, []
        for i in range(0, len(tab), step):
            sl = slice(i, i + step)
            a, w = (tuple(a3[sl].T), tuple(w3[sl].T)) if cols else (a3[sl], w3[sl])
            r, carry = fn(tab["t_s"][sl], a, w, tab["flags"][sl] == 0, carry)
            rows.append(r)
        outs.append(np.concatenate(rows))
    before, now, columns = outs
    assert columns.tobytes() == now.tobytes()  # three columns instead of an (n, 3) array
    assert before.size >= 2  # the two stops give poses
    assert before.tobytes() == now.tobytes()  # bit for bit


def test_one_revolution_solve_is_the_batched_one():
    rng = np.random.default_rng(4)
    sums = rng.standard_normal((50, revs._N_SUMS))
    sums[:, revs._W] = 2 * np.pi + rng.uniform(-0.1, 0.1, 50)
    sums[:, revs._POW + 1] = 0.5 + rng.uniform(0, 0.1, 50)  # Σw·ϑ² > 0: a sound Gram matrix
    for row in sums:
        a, m2, md = revs._solve_revs(row[None, :])
        b, n2, nd = revs._solve_one(row)
        assert a.tobytes() == b.tobytes() and m2.tobytes() == n2.tobytes() \
            and md.tobytes() == nd.tobytes()


def full_matrix_model_fit(st, still, b0=0j, lam_b=1 / 0.05 ** 2, bz_prior_g=0.05,
                          iterations=2, full=True):
    """The per-revolution fit as it was: the 6×6 normal matrix, its variances only."""
    f = solve_with_still(st, still, b0, lam_b, bz_prior_g, iterations, full=True)
    if full or f is None:
        return f
    return Fit(f.b, f.c, f.s2, f.var_b_model, f.var_c_model, f.n, f.s2_t, f.var_b_model,
               f.var_c_model)


@pytest.mark.parametrize("poses", [1, 2, 5])
def test_reduced_sphere_gives_the_full_fit(poses):
    rng = np.random.default_rng(poses)
    z = -rng.uniform(30, 120, 200) + 1j * rng.normal(0, 0.5, 200)
    c, b = 0.018 * np.exp(-0.7j), 0.02 - 0.03j
    y = b + c * z + 0.02 * (rng.standard_normal(200) + 1j * rng.standard_normal(200))
    st = Stats.from_rows(z, y, rng.uniform(0.5, 1.5, 200))
    ang = rng.uniform(0, 2 * np.pi, poses)
    rows = np.zeros(poses, STILL_DTYPE)
    rows["ax_g"], rows["ay_g"] = np.cos(ang) + 0.02, np.sin(ang) - 0.03
    rows["az_g"], rows["var_g2"], rows["n_samples"] = 0.01, 4e-6, 300
    still = StillStats().add(rows)
    fast = solve_with_still(st, still, full=False)
    ref = full_matrix_model_fit(st, still, full=False)
    for name in ("b", "c", "s2", "s2_t", "n"):
        assert getattr(fast, name) == pytest.approx(getattr(ref, name), rel=1e-9, abs=1e-15)
    for name in ("var_b", "var_c", "var_b_model", "var_c_model"):
        assert getattr(fast, name) == pytest.approx(getattr(ref, name), rel=1e-9)
    assert still.reduced(400.0) is still.reduced(400.0)  # once per pose set


def test_online_steps_as_before(monkeypatch):
    """Chunk by chunk through stops and a knock: every step's α, σ and flag as before."""
    unit, table = ride_with_stops(2, knock_deg=2.0)
    geo = Geometry(unit.beta_deg, unit.crank_length_mm, unit.imu_offset_mm)

    def run():
        est, out = OnlineEstimator(geo), []
        for i in range(0, len(table), 50):
            e = est.update(table[i:i + 50])
            out.append((np.nan if e.alpha_deg is None else e.alpha_deg,
                        np.nan if e.sigma_deg is None else e.sigma_deg, e.jumps, e.revolutions))
        return np.array(out)

    now = run()
    with monkeypatch.context() as m:
        m.setattr(robust, "_still_model_fit",
                  lambda st, still, b0, lam_b, bz, it: full_matrix_model_fit(
                      st, still, b0, lam_b, bz, it, full=False))
        m.setattr(revs, "_solve_one", lambda sums: revs._solve_revs(sums[None, :]))
        m.setattr(online, "still_blocks", lambda t, a, w, ok, carry, gap_s: still_blocks_before(
            t, np.column_stack(a), np.column_stack(w), ok, carry, gap_s=gap_s))
        before = run()
    assert now[-1, 2] == 1  # the knock is flagged, once
    assert np.array_equal(now[:, 2:], before[:, 2:])
    assert np.array_equal(np.isnan(now[:, :2]), np.isnan(before[:, :2]))
    ok = np.isfinite(before[:, 1]) & (before[:, 1] < 1.0)  # α determined (σ under 1°)
    d_alpha = np.abs([wrap_deg(v) for v in (now[ok, 0] - before[ok, 0])])
    assert d_alpha.max() < 1e-9
    assert np.max(np.abs(now[ok, 1] - before[ok, 1])) < 1e-9


def test_stats_minus_takes_revolutions_out_exactly():
    rng = np.random.default_rng(4)
    z = rng.uniform(40, 120, 300) + 1j * rng.normal(0, 0.5, 300)
    y = 0.02 - 0.01j + (0.01 + 0.003j) * z + rng.normal(0, 0.01, 300) * (1 + 1j)
    w = rng.uniform(0.5, 1.5, 300)
    head = Stats.from_rows(z[:200], y[:200], w[:200])
    both = Stats.from_rows(z, y, w).minus(Stats.from_rows(z[200:], y[200:], w[200:]))
    for name in ("n", "s_z", "s_zz", "s_y", "s_zy", "s_yy", "count", "s_y2", "s_zy2", "s_z2"):
        assert getattr(both, name) == pytest.approx(getattr(head, name), rel=1e-9)
    np.testing.assert_allclose(both.q, head.q, rtol=1e-9, atol=1e-9 * np.abs(head.q).max())
    np.testing.assert_allclose(both.q2, head.q2, rtol=1e-9, atol=1e-9 * np.abs(head.q2).max())
    fa, fb = robust.solve(head), robust.solve(both)
    assert fb.c == pytest.approx(fa.c, rel=1e-9) and fb.var_c == pytest.approx(fa.var_c, rel=1e-6)
