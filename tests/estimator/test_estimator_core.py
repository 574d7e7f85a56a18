"""The estimator on a small self-contained kinematic generator (spec/estimator.md signs).

The generator writes the specific force at O' in IMU axes straight from the
spec: ``f = (−ω²ρ·u + ω̇ρ·v)/g + g_up`` with u along CO' (N turned by δ), IMU
x = N turned by α + β, gravity turning as ``e^{−iθ}`` in the crank frame.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pedalcal.estimator import (
    JSON_KEYS,
    Geometry,
    NoUsableData,
    OnlineEstimator,
    PaperParams,
    RobustParams,
    correct_alpha,
    delta_deg,
    estimate,
    initial_state,
    paper,
    power,
    step,
    wrap_deg,
)
from pedalcal.estimator.geometry import alpha_est_from_alpha
from pedalcal.estimator.revolutions import revolutions
from pedalcal.protocol import table_from_columns

G = 9.80665
GEO = Geometry(0.24, 175.0, 10.0)


def ride(alpha_deg=65.19, geometry=GEO, duration_s=600.0, rate=100.0, rpm=None, ripple=0.03,
         bias_g=(0.0, 0.0), noise_g=0.002, gyro_bias_dps=0.0, gyro_scale=1.0, vib_g=0.0,
         seed=0, alpha_jump=None, ft_n=150.0, fn_n=120.0):
    """A ride in the interchange table, and the true ψ = α + β − δ."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(duration_s * rate)) / rate
    if rpm is None:
        rpm = 85 + 12 * np.sin(2 * np.pi * t / 150) + 5 * np.sin(2 * np.pi * t / 37)
    w0 = np.broadcast_to(np.asarray(rpm, float), t.shape) * 2 * np.pi / 60
    th0 = np.cumsum(w0) / rate
    w = w0 * (1 + ripple * np.sin(2 * th0))
    th = np.cumsum(w) / rate
    wd = np.gradient(w, t)
    a = np.full(t.size, math.radians(alpha_deg))
    if alpha_jump is not None:
        a[t >= alpha_jump[0]] += math.radians(alpha_jump[1])
    b = math.radians(geometry.beta_deg)
    big_r, r = geometry.crank_length_mm * 1e-3, geometry.imu_offset_mm * 1e-3
    ab = a + b
    d = np.arctan2(r * np.sin(ab), big_r + r * np.cos(ab))
    rho = np.hypot(big_r + r * np.cos(ab), r * np.sin(ab))
    f = ((-w ** 2 * rho + 1j * wd * rho) / G * np.exp(1j * d) + 1j * np.exp(-1j * th)) \
        * np.exp(-1j * ab)
    f = f + complex(*bias_g)
    f = f + (noise_g + vib_g) * (rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    force = (fn_n * (1 + 0.5 * np.cos(th)) + 1j * ft_n * (1 + np.sin(2 * th))) * np.exp(-1j * a)
    table = table_from_columns(
        t_s=t, seq=np.arange(t.size) % 65536, fb1_kgf=force.real / G, fb2_kgf=force.imag / G,
        ax_g=f.real, ay_g=f.imag, wz_dps=np.rad2deg(w) * gyro_scale + gyro_bias_dps)
    return table, np.rad2deg(ab - d)


def err(a, b):
    return wrap_deg(a - b)


# --- geometry: eqs. 2 and 10 -------------------------------------------------------------


def test_fixed_point_reproduces_table_ii():
    alpha, delta = correct_alpha(62.62, Geometry(0.24, 175.0, 10.0))
    assert delta == pytest.approx(2.909, abs=0.002)  # the paper prints 2.91
    assert alpha == pytest.approx(65.29, abs=0.002)  # the paper prints 65.29
    # it is a fixed point of eq. 10 with eq. 2 ...
    assert alpha == pytest.approx(62.62 - 0.24 + delta_deg(alpha, 0.24, 175.0, 10.0), abs=1e-9)
    # ... and not the one-shot δ(α_est, β), which would give 65.22
    one_shot = delta_deg(62.62, 0.24, 175.0, 10.0)
    assert one_shot == pytest.approx(2.84, abs=0.01)
    assert alpha_est_from_alpha(alpha, GEO) == pytest.approx(62.62, abs=1e-9)


@pytest.mark.parametrize("alpha", [-179.0, -90.0, 0.0, 33.0, 120.0, 180.0])
def test_correction_inverts_everywhere(alpha):
    psi = alpha_est_from_alpha(alpha, GEO)
    back, _ = correct_alpha(psi, GEO)
    assert err(back, alpha) == pytest.approx(0.0, abs=1e-8)


# --- revolutions ------------------------------------------------------------------------


def test_revolutions_same_in_chunks_and_gravity_cancels():
    table, _ = ride(duration_s=60, gyro_scale=1.01, gyro_bias_dps=0.5)
    om = np.deg2rad(table["wz_dps"])
    args = (table["t_s"], om, table["ax_g"], table["ay_g"], om > 3)
    whole, _ = revolutions(*args)
    rng = np.random.default_rng(3)
    parts, carry, i = [], None, 0
    while i < len(table):
        j = i + int(rng.integers(1, 40))
        rows, carry = revolutions(*(x[i:j] for x in args), carry)
        parts.append(rows)
        i = j
    chunked = np.concatenate(parts)
    assert len(whole) == len(chunked) > 60
    for name in ("ax_g", "ay_g", "zr", "zi"):
        np.testing.assert_allclose(chunked[name], whole[name], rtol=1e-9, atol=1e-9)
    # revolutions end at the dead centres: one true turn each, which the gyro (1 % high)
    # measures as 2π·1.01; the first of a stretch is 2π, the second shifted by up to π/2
    turns = whole["weight_rad"]
    assert np.all((1.5 * np.pi <= turns) & (turns <= 2.5 * np.pi))
    assert np.median(turns) == pytest.approx(2 * np.pi * 1.01, abs=0.02)
    # gravity (1 G turning) is gone from the means: what remains is centripetal
    cpt = np.abs(whole["ax_g"] + 1j * whole["ay_g"])
    rho_m = 1e-3 * math.hypot(175 + 10 * math.cos(math.radians(65.43)),
                              10 * math.sin(math.radians(65.43)))
    expect = np.abs(whole["zr"] + 1j * whole["zi"]) * rho_m / G / 1.01 ** 2  # gyro reads 1 % high
    assert np.max(np.abs(cpt - expect)) < 0.005


def test_revolutions_break_at_gaps_and_stops():
    table, _ = ride(duration_s=30)
    om = np.deg2rad(table["wz_dps"])
    keep = np.ones(len(table), bool)
    keep[1000:1010] = False  # 0.1 s lost
    t = table["t_s"][keep]
    rows, _ = revolutions(t, om[keep], table["ax_g"][keep], table["ay_g"][keep], om[keep] > 3)
    assert not np.any((rows["t_start_s"] < 10.0) & (rows["t_end_s"] > 10.1))
    stopped, _ = revolutions(t, om[keep] * 0, table["ax_g"][keep], table["ay_g"][keep],
                             np.zeros(t.size, bool))
    assert stopped.size == 0


# --- the paper's method --------------------------------------------------------------------


def test_closed_form_equals_numerical_argmin_of_eq9():
    rng = np.random.default_rng(5)
    for _ in range(20):
        ax, ay = rng.normal(size=2)
        closed = paper.alpha_est_closed_form(ax, ay)
        neg, pos = paper.alpha_est_argmin(ax, ay)
        assert err(neg, closed) == pytest.approx(0.0, abs=1e-5)
        assert err(pos, closed + 180.0) == pytest.approx(0.0, abs=1e-5)
        assert paper.cost_eq9(closed, ax, ay) < 1e-20
        # ā_N is negative on the closed-form branch (specific force)
        a = math.radians(closed)
        assert math.cos(a) * ax - math.sin(a) * ay < 0


def steady_blocks(duration_s=1500):
    t = np.arange(int(duration_s * 100)) / 100
    return np.select([t % 300 < 100, t % 300 < 200], [80.0, 92.0], 86.0)


def test_paper_method_on_its_own_setting():
    table, psi = ride(duration_s=1500, rpm=steady_blocks(), noise_g=0.01)
    res = estimate(table, GEO, method="paper")
    assert abs(err(res.alpha_deg, 65.19)) < 0.15
    assert abs(err(res.alpha_est_deg, psi[0])) < 0.15
    assert len(res.windows) == 5 and all(w.used_samples > 0 for w in res.windows)
    assert res.window_std_deg is not None and res.sigma_deg is not None
    assert res.details["argmin_vs_closed_form_deg"] < 1e-4
    assert 0 < res.used_samples < res.samples
    assert res.accel_bias_g is None


def test_paper_selection_follows_section_iii_a():
    p = PaperParams()
    t = np.arange(0, 40, 0.01)
    omega = np.where(t < 20, 9.0, 9.0 + 0.5 * (t - 20))  # steady, then accelerating
    sel = paper.selection(t, omega, np.gradient(omega, t), p)
    assert not sel[t < p.t_omega_s + p.t_hold_s - 0.02].any()  # needs T_ω history + T_hold
    assert sel[(t > 8) & (t < 19.9)].all()
    assert not sel[t > 20.5].any()  # |mean ω̇| over T_ω above 0.06
    slow = paper.selection(t, np.full(t.size, 5.0), np.zeros(t.size), p)
    assert not slow.any()  # below ω_min


def test_paper_method_breaks_under_bias_robust_does_not():
    # 50 mG across the centripetal direction (u = e^{−iψ} in IMU axes)
    b = 0.05j * np.exp(-1j * math.radians(alpha_est_from_alpha(65.19, GEO)))
    table, psi = ride(duration_s=1200, rpm=steady_blocks(1200), bias_g=(b.real, b.imag))
    pap = estimate(table, GEO, method="paper")
    rob = estimate(table, GEO)
    assert abs(err(pap.alpha_deg, 65.19)) > 1.5  # spec/estimator.md: ~2.4° at 80–90 rpm
    assert abs(err(rob.alpha_deg, 65.19)) < 0.05
    assert abs(err(rob.alpha_deg, 65.19)) < 3 * rob.sigma_deg


def test_paper_no_selection_is_no_usable_data():
    table, _ = ride(duration_s=120)  # cadence never steady enough
    with pytest.raises(NoUsableData):
        estimate(table, GEO, method="paper", params=PaperParams(omega_dot_avg_max=1e-9))


# --- the robust method ---------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_robust_with_every_sensor_error(seed):
    rng = np.random.default_rng(seed)
    alpha = float(rng.uniform(-180, 180))
    geo = Geometry(float(rng.uniform(-3, 3)), float(rng.uniform(165, 175)),
                   float(rng.uniform(6, 14)))
    table, psi = ride(alpha, geo, duration_s=900, bias_g=tuple(rng.uniform(-0.05, 0.05, 2)),
                      gyro_bias_dps=float(rng.uniform(-0.5, 0.5)),
                      gyro_scale=float(rng.uniform(0.99, 1.01)), vib_g=0.02, seed=seed)
    res = estimate(table, geo)
    e = err(res.alpha_deg, alpha)
    assert res.sigma_deg is not None
    assert abs(e) < 3 * res.sigma_deg + 1e-3
    assert abs(e) < 0.05
    assert res.warnings == []
    assert res.accel_bias_g is not None
    assert res.used_samples > 0.9 * res.samples


def test_single_cadence_says_so():
    table, psi = ride(duration_s=600, rpm=np.full(60000, 88.0), ripple=0.0,
                      bias_g=(0.02, -0.03))
    res = estimate(table, GEO)
    assert res.sigma_deg is not None and res.sigma_deg > 0.5
    assert any("cadence" in w for w in res.warnings)
    assert abs(err(res.alpha_deg, 65.19)) < 3 * res.sigma_deg


def test_too_little_riding():
    table, _ = ride(duration_s=6)
    res = estimate(table, GEO)
    assert any("too little riding" in w for w in res.warnings)
    with pytest.raises(NoUsableData):
        estimate(ride(duration_s=1.0)[0], GEO)
    still = table.copy()
    still["wz_dps"] = 0.0
    with pytest.raises(NoUsableData):
        estimate(still, GEO)


def test_branch_rule_with_reversed_accelerometer():
    table, _ = ride(duration_s=300, bias_g=(0.01, 0.01))
    flipped = table.copy()
    flipped["ax_g"] *= -1
    flipped["ay_g"] *= -1
    for method in ("robust", "paper"):
        if method == "paper":
            flipped_steady = ride(duration_s=900, rpm=steady_blocks(900))[0]
            flipped_steady["ax_g"] *= -1
            flipped_steady["ay_g"] *= -1
            res = estimate(flipped_steady, GEO, method="paper")
        else:
            res = estimate(flipped, GEO)
        assert abs(err(res.alpha_deg, 65.19)) < 0.5, method
        assert any("branch" in w for w in res.warnings), method


def test_json_has_exactly_the_cli_keys():
    table, _ = ride(duration_s=400)
    for method in ("robust", "paper"):
        out = estimate(table, GEO, method=method, window_s=100).to_json()
        assert tuple(out) == JSON_KEYS
        json.dumps(out)
        assert set(out["windows"][0]) == {"start_s", "end_s", "alpha_est_deg", "alpha_deg",
                                          "used_samples"}
    assert len(out["windows"]) == 4


# --- online ---------------------------------------------------------------------------------


def test_online_gives_the_batch_answer():
    table, _ = ride(duration_s=900, bias_g=(0.03, -0.04), gyro_scale=1.008, vib_g=0.02)
    batch = estimate(table, GEO)
    est = OnlineEstimator(GEO)
    rng = np.random.default_rng(0)
    i, seen = 0, []
    while i < len(table):
        j = i + int(rng.integers(5, 400))
        seen.append(est.update(table[i:j]))
        i = j
    last = seen[-1]
    assert abs(last.alpha_deg - batch.alpha_deg) < min(0.02, batch.sigma_deg / 10)
    assert last.sigma_deg == pytest.approx(batch.sigma_deg, rel=1e-3)
    assert last.energy_j == pytest.approx(batch.energy_j, rel=1e-3)
    assert not any(e.jump for e in seen)
    # updated at least once per revolution: the count of revolutions moves by ≤ 1 per ~0.7 s
    revs = np.array([e.revolutions for e in seen])
    assert revs[-1] == batch.details["revolutions"]


def test_online_memory_is_bounded():
    p = RobustParams()
    short, _ = ride(duration_s=60)
    long, _ = ride(duration_s=1200)
    s1, _ = step(initial_state(p), short, GEO, p)
    s2, _ = step(initial_state(p), long, GEO, p)
    assert s1.ring.shape == s2.ring.shape == (p.ring_revs, 7)
    assert len(s2.jumps) == 0


def test_step_does_not_mutate_its_input_state():
    table, _ = ride(duration_s=30)
    s0 = initial_state()
    s1, _ = step(s0, table[:1000], GEO)
    ring_before = s1.ring.copy()
    step(s1, table[1000:], GEO)
    np.testing.assert_array_equal(s1.ring, ring_before)
    assert s0.rows_total == 0


def test_online_tracks_a_knock_and_flags_it():
    jump_t = 600.0
    table, _ = ride(duration_s=jump_t + 180, alpha_jump=(jump_t, 2.0), bias_g=(0.03, 0.02),
                    vib_g=0.01)
    est = OnlineEstimator(GEO)
    flagged_at = None
    for i in range(0, len(table), 50):
        e = est.update(table[i:i + 50])
        if e.jump and flagged_at is None:
            flagged_at = e.t_device_s
        if 60 < e.t_device_s < jump_t:
            assert abs(err(e.alpha_deg, 65.19)) < 0.2
    assert flagged_at is not None and jump_t < flagged_at < jump_t + 30
    assert abs(err(e.alpha_deg, 67.19)) < 0.2  # 3 minutes after the knock
    assert e.jumps == 1
    batch = estimate(table, GEO)
    assert any("changed" in w for w in batch.warnings)
    assert abs(err(batch.alpha_deg, 67.19)) < 0.2


def test_no_false_jump_on_a_long_noisy_ride():
    table, _ = ride(duration_s=2400, bias_g=(0.04, -0.02), vib_g=0.05, gyro_scale=0.992,
                    seed=9)
    res = estimate(table, GEO)
    assert res.details["jumps"] == []


# --- power and energy -------------------------------------------------------------------------


def test_forces_power_energy():
    f_n, f_t = power.forces_nt(np.array([1.0]), np.array([0.0]), 90.0)
    assert f_n[0] == pytest.approx(0.0, abs=1e-12) and f_t[0] == pytest.approx(1.0)
    p = power.power_w(np.full(101, 100.0), np.full(101, 9.0), 0.175)
    assert p[0] == pytest.approx(315.0)
    assert power.energy_j(p, np.linspace(0, 10, 101)) == pytest.approx(3150.0)


def test_energy_sensitivity_matches_radial_to_tangential_ratio():
    table, _ = ride(duration_s=120, ft_n=150.0, fn_n=170.0)
    fb1, fb2 = table["fb1_kgf"] * G, table["fb2_kgf"] * G
    om = np.deg2rad(table["wz_dps"])
    errs = power.energy_error(fb1, fb2, om, table["t_s"], 65.19, np.array([-1.0, 0.0, 1.0]))
    assert errs[1] == pytest.approx(0.0, abs=1e-12)
    f_n, f_t = power.forces_nt(fb1, fb2, 65.19)
    slope = math.radians(1.0) * power.energy_j(f_n * om, table["t_s"]) \
        / power.energy_j(f_t * om, table["t_s"])
    assert errs[2] == pytest.approx(slope, rel=0.02)
    assert 0.015 < abs(errs[2]) < 0.025  # about 2 %/deg, like the paper's Fig. 7


def test_forgetting_tracks_without_the_detector():
    p = RobustParams(forget_revs=150.0, cusum_h=1e9)  # detector off: forgetting alone
    table, _ = ride(duration_s=780, alpha_jump=(600.0, 2.0), bias_g=(0.02, 0.01))
    _, e = step(initial_state(p), table, GEO, p)
    assert abs(err(e.alpha_deg, 67.19)) < 0.2
    assert e.jumps == 0


def test_paper_method_causal_filter_agrees():
    table, _ = ride(duration_s=900, rpm=steady_blocks(900))
    zero_phase = estimate(table, GEO, method="paper")
    causal = estimate(table, GEO, method="paper", params=PaperParams(causal=True))
    assert abs(err(causal.alpha_deg, zero_phase.alpha_deg)) < 0.1
    assert abs(err(causal.alpha_deg, 65.19)) < 0.15


def test_paper_online_step_matches_the_causal_batch():
    table, _ = ride(duration_s=900, rpm=steady_blocks(900))
    batch = estimate(table, GEO, method="paper", params=PaperParams(causal=True))
    st = paper.PaperOnlineState()
    seen = []
    for i in range(0, len(table), 100):
        st, out = paper.paper_step(st, table[i:i + 100])
        seen += out["windows"]
    assert [w["window"] for w in seen] == [0, 1]  # the third is still open
    for w, b in zip(seen, batch.windows, strict=False):
        assert abs(err(w["alpha_est_deg"], b.alpha_est_deg)) < 0.05
        assert w["used_samples"] == pytest.approx(b.used_samples, rel=0.02)
    assert out["current_deg"] is not None
    assert abs(err(out["mean_deg"], alpha_est_from_alpha(65.19, GEO))) < 0.15
