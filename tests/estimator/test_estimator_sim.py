"""The estimators on the fake meter's physics (pedalcal.replay.physics), a few rides."""

from __future__ import annotations

import numpy as np
import pytest

from pedalcal.estimator import Geometry, OnlineEstimator, estimate, wrap_deg
from pedalcal.replay.physics import UnitParams, simulate_ride
from pedalcal.replay.profiles import RIDES_DIR, RideProfile, load_profile, synthetic_profile


def unit_with_errors(seed: int, **kw) -> UnitParams:
    rng = np.random.default_rng(seed)
    return UnitParams.random(
        rng, beta_deg=float(rng.uniform(-3, 3)), crank_length_mm=float(rng.uniform(165, 175)),
        imu_offset_mm=float(rng.uniform(6, 14)),
        gyro_bias_dps=tuple(float(v) for v in rng.uniform(-0.5, 0.5, 3)),
        gyro_scale=float(rng.uniform(0.99, 1.01)),
        gauge_zero_kgf=tuple(float(v) for v in rng.uniform(-0.5, 0.5, 2)),
        vibration_g_rms=float(rng.uniform(0.0, 0.1)), **kw)


def geometry(u: UnitParams) -> Geometry:
    return Geometry(u.beta_deg, u.crank_length_mm, u.imu_offset_mm)


def part(profile: RideProfile, t0: float, t1: float) -> RideProfile:
    m = (profile.t_s >= t0) & (profile.t_s <= t1)
    return RideProfile(profile.t_s[m] - t0, profile.cadence_rpm[m], profile.power_w[m],
                       profile.speed_mps[m], profile.grade_pct[m], profile.standing[m])


@pytest.mark.parametrize("seed", [3, 4])
def test_robust_on_a_real_road_profile(seed):
    road = load_profile(RIDES_DIR / "vector-road-78min.csv")
    unit = unit_with_errors(seed)
    sim = simulate_ride(unit, part(road, 900, 1560), seed=seed)
    res = estimate(sim.table, geometry(unit))
    e = wrap_deg(res.alpha_deg - unit.alpha_deg)
    assert res.sigma_deg is not None
    assert abs(e) < 3 * res.sigma_deg
    assert abs(e) < 0.1
    assert res.accel_bias_g[0] == pytest.approx(unit.accel_bias_g[0], abs=0.01)
    assert res.details["jumps"] == []


def test_paper_method_on_steady_blocks():
    unit = UnitParams(alpha_deg=65.19, beta_deg=0.24)
    prof = synthetic_profile([("steady", 300, r, 220) for r in (82, 90, 86, 78)], seed=0,
                             jitter=False)
    sim = simulate_ride(unit, prof, seed=1, lean=False)
    res = estimate(sim.table, geometry(unit), method="paper")
    assert abs(wrap_deg(res.alpha_deg - 65.19)) < 0.15
    assert len(res.windows) == 4


def test_online_flags_a_knock_in_the_simulator():
    prof = synthetic_profile([("ramp", 200, 75, 95, 180, 260), ("ramp", 200, 95, 80, 260, 200),
                              ("steady", 200, 88, 230)], seed=5)
    unit = unit_with_errors(7, alpha_deg=-40.0)
    knocked = unit.with_(alpha_deg=-38.0)  # same sensor, turned 2° on the spindle
    first = simulate_ride(unit, prof, seed=1).table
    second = simulate_ride(knocked, part(prof, 300, 500), seed=2).table.copy()
    second["t_s"] += first["t_s"][-1] + 0.01
    table = np.concatenate([first, second])
    est = OnlineEstimator(geometry(unit))
    flagged = []
    for i in range(0, len(table), 25):
        e = est.update(table[i:i + 25])
        if e.jump:
            flagged.append(e.t_device_s)
    t_knock = float(first["t_s"][-1])
    assert len(flagged) == 1 and t_knock < flagged[0] < t_knock + 30
    assert abs(wrap_deg(e.alpha_deg - (-38.0))) < 0.2  # 200 s of riding after the knock


def test_online_flags_a_knock_on_gravel_where_alpha_is_uncertain():
    # an indoor-trainer stretch on heavy gravel: little cadence spread and no stop, so the
    # bias and α are confounded and σ of α stays above 0.25° (the detector used to wait
    # for σ below that and never armed); the prediction at the usual cadence is sharp
    from pedalcal.replay.road import ROADS

    prof = load_profile(RIDES_DIR / "indoor-trainer-38min.csv")
    road = ROADS["gravel"].scaled(1.4)
    unit = unit_with_errors(1).with_(vibration_g_rms=0.0)
    knocked = unit.with_(alpha_deg=unit.alpha_deg + 2.0)
    first = simulate_ride(unit, part(prof, 963, 1563), seed=1, road=road).table
    second = simulate_ride(knocked, part(prof, 1563, 1743), seed=101, road=road).table.copy()
    t_knock = float(first["t_s"][-1])
    second["t_s"] += t_knock + 0.01
    table = np.concatenate([first, second])
    est = OnlineEstimator(geometry(unit))
    flagged, before = [], None
    for i in range(0, len(table), 500):
        e = est.update(table[i:i + 500])
        if e.t_device_s <= t_knock:
            before = e
        if e.jump:
            flagged.append(e.t_device_s - t_knock)
    assert before.sigma_deg > 0.25  # the hard case
    assert len(flagged) == 1 and 0 < flagged[0] < 60
    err_before = wrap_deg(before.alpha_deg - unit.alpha_deg)
    err_after = wrap_deg(e.alpha_deg - knocked.alpha_deg)
    # the bias error is shared across the knock: after it the error is the one before,
    # plus what 3 minutes of new riding add (without the flag it was 0.6° off the step)
    assert abs(err_after - err_before) < 0.15
    assert abs(err_after) < 3 * e.sigma_deg
    # the refit's bias prior is the fit of the ride before the knock, not pulled by the
    # revolutions between the knock and the flag
    b_first = estimate(first, geometry(unit)).accel_bias_g
    assert abs(est.state.b0 - complex(*b_first)) < 0.5e-3


def test_revolutions_end_at_the_dead_centres():
    from pedalcal.estimator import RobustParams, online
    from pedalcal.estimator.revolutions import revolutions

    unit = unit_with_errors(7).with_(gyro_scale=1.012)  # the gyro drifts 4° a turn
    prof = synthetic_profile([("ramp", 90, 60, 100, 150, 250), ("steady", 60, 85, 200)], seed=2)
    sim = simulate_ride(unit, prof, seed=3, road="rough")
    tab = sim.table
    p = RobustParams()
    omega, ok, _, _ = online.table_signals(tab, p)
    args = (tab["t_s"], omega, tab["ax_g"], tab["ay_g"], ok)
    rows, _ = revolutions(*args)
    free, _ = revolutions(*args, align=False)
    i_end = np.searchsorted(tab["t_s"], rows["t_end_s"])
    # physics' θ is 0 at top dead centre: every end after the first two of a stretch sits
    # within the sample grid (~5°) plus the estimate's jitter of a dead centre
    theta = sim.truth["theta_rad"][i_end]
    off = np.degrees((theta + np.pi / 2) % np.pi - np.pi / 2)
    assert rows.size > 150
    assert np.percentile(np.abs(off[2:]), 90) < 6.0
    assert np.max(np.abs(off[2:])) < 12.0
    # without alignment the ends drift through every phase
    theta_free = sim.truth["theta_rad"][np.searchsorted(tab["t_s"], free["t_end_s"])]
    off_free = np.degrees((theta_free + np.pi / 2) % np.pi - np.pi / 2)
    assert np.percentile(np.abs(off_free), 90) > 45.0
