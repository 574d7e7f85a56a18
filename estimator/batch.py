"""``estimate(table, geometry, method)``: the installation angle from a whole recording."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pedalcal.protocol.messages import G_MPS2

from . import online, paper, power
from .errors import EstimatorError, NoUsableData
from .geometry import Geometry, correct_alpha, wrap_deg
from .robust import RobustParams, window_psi_deg

METHODS = ("robust", "paper")
JSON_KEYS = ("alpha_deg", "alpha_est_deg", "beta_deg", "delta_deg", "sigma_deg", "method",
             "samples", "used_samples", "windows", "accel_bias_g", "mean_power_w", "energy_j",
             "warnings")


@dataclass(frozen=True)
class Window:
    """One row of the per-window table (the paper's Table I)."""

    start_s: float
    end_s: float
    alpha_est_deg: float | None
    alpha_deg: float | None
    used_samples: int

    def to_json(self) -> dict[str, Any]:
        return {"start_s": self.start_s, "end_s": self.end_s,
                "alpha_est_deg": self.alpha_est_deg, "alpha_deg": self.alpha_deg,
                "used_samples": self.used_samples}


@dataclass(frozen=True)
class EstimateResult:
    """The answer of :func:`estimate`; ``to_json()`` has exactly spec/cli.md's keys.

    ``window_mean_deg``/``window_std_deg`` are the mean ± standard deviation
    of the windows' α_est (Table I); ``details`` holds method-specific numbers
    (revolutions, fitted radius, jumps ...).
    """

    alpha_deg: float
    alpha_est_deg: float
    beta_deg: float
    delta_deg: float
    sigma_deg: float | None
    method: str
    samples: int
    used_samples: int
    windows: list[Window]
    accel_bias_g: tuple[float, float] | None
    mean_power_w: float
    energy_j: float
    warnings: list[str]
    geometry: Geometry
    window_mean_deg: float | None = None
    window_std_deg: float | None = None
    details: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``pedalcal estimate --json`` (spec/cli.md)."""
        return {
            "alpha_deg": self.alpha_deg, "alpha_est_deg": self.alpha_est_deg,
            "beta_deg": self.beta_deg, "delta_deg": self.delta_deg,
            "sigma_deg": self.sigma_deg, "method": self.method, "samples": self.samples,
            "used_samples": self.used_samples, "windows": [w.to_json() for w in self.windows],
            "accel_bias_g": list(self.accel_bias_g) if self.accel_bias_g is not None else None,
            "mean_power_w": self.mean_power_w, "energy_j": self.energy_j,
            "warnings": list(self.warnings),
        }


def ride_power(table: np.ndarray, alpha_deg: float, crank_length_mm: float
               ) -> tuple[float, float]:
    """Energy (eq. 15) and mean power of a table at ``alpha_deg``: (J, W)."""
    if len(table) < 2:
        return 0.0, 0.0
    f_n, f_t = power.forces_nt(table["fb1_kgf"] * G_MPS2, table["fb2_kgf"] * G_MPS2, alpha_deg)
    p = power.power_w(f_t, np.deg2rad(table["wz_dps"]), crank_length_mm * 1e-3)
    t = table["t_s"]
    e = power.energy_j(p, t)
    span = float(t[-1] - t[0])
    return e, (e / span if span > 0 else 0.0)


def estimate(table: np.ndarray, geometry: Geometry, method: str = "robust",
             params: RobustParams | paper.PaperParams | None = None,
             window_s: float | None = None) -> EstimateResult:
    """The installation angle α from a recording.

    Parameters
    ----------
    table : ndarray, shape (n,), dtype TABLE_DTYPE
        The interchange table (device time, engineering units).
    geometry : Geometry
        β, crank length R and IMU offset r.
    method : {"robust", "paper"}
    params : RobustParams or PaperParams, optional
        Settings of the method (defaults: spec/estimator.md and the paper).
    window_s : float, optional
        Length of the per-window table (default 300 s); overrides ``params``.

    Returns
    -------
    EstimateResult

    Raises
    ------
    NoUsableData
        Nothing in the recording that the method can use.
    EstimatorError
        Unknown method or wrong parameters.
    """
    if method not in METHODS:
        raise EstimatorError(f"unknown method {method!r} (expected {' or '.join(METHODS)})")
    if method == "paper":
        p = params if isinstance(params, paper.PaperParams) else paper.PaperParams()
        if window_s is not None:
            p = paper.PaperParams(**{**p.__dict__, "window_s": float(window_s)})
        return _paper(table, geometry, p)
    p = params if isinstance(params, RobustParams) else RobustParams()
    return _robust(table, geometry, p, 300.0 if window_s is None else float(window_s))


def _check_window(window_s: float) -> None:
    if not window_s > 0:
        raise EstimatorError(f"window must be positive, got {window_s} s")


def _paper(table: np.ndarray, geometry: Geometry, p: paper.PaperParams) -> EstimateResult:
    _check_window(p.window_s)
    if len(table) < 10:
        raise NoUsableData(f"only {len(table)} samples")
    sig = paper.prepare(table, p)
    wins = paper.windows(sig, p)
    used = [w for w in wins if w.alpha_est_deg is not None]
    warnings: list[str] = []
    if not used:
        raise NoUsableData(
            "the paper's data selection kept no samples (no steady pedalling above "
            f"{p.omega_min_rad_s} rad/s for {p.t_hold_s} s)")
    # Table I: mean ± std of α_est over windows (unwrapped around the first)
    ref = used[0].alpha_est_deg
    psis = np.array([ref + wrap_deg(w.alpha_est_deg - ref) for w in used])
    fb = np.array([w.mean_fb_n for w in used]).mean(axis=0)
    psi_mean = float(np.mean(psis))
    alpha, delta = correct_alpha(psi_mean, geometry)
    # branch rule: the rider drives the crank, so the mean F_T is positive (eq. 3)
    flip = 0.0
    if paper.mean_ft(tuple(fb), alpha) < 0:
        flip = 180.0
        warnings.append("mean F_T is negative on the centripetal branch: taking the other "
                        "minimiser of eq. 9 (check the accelerometer's sign convention)")
        psis = psis + 180.0
        psi_mean += 180.0
        alpha, delta = correct_alpha(psi_mean, geometry)
    std = float(np.std(psis, ddof=1)) if psis.size > 1 else None
    sigma = std / math.sqrt(psis.size) if std is not None else None
    if sigma is None:
        warnings.append("only one window with selected data: no standard deviation")
    n_sel = int(sig.selected.sum())
    frac = n_sel / max(len(table), 1)
    if frac < 0.05:
        warnings.append(f"the data selection kept only {100 * frac:.1f} % of the samples")
    warnings.append("the paper's method does not model accelerometer bias; "
                    "use --method robust on real units")
    rows = []
    for w in wins:
        if w.alpha_est_deg is None:
            rows.append(Window(w.start_s, w.end_s, None, None, 0))
            continue
        pw = wrap_deg(w.alpha_est_deg + flip)
        rows.append(Window(w.start_s, w.end_s, pw, correct_alpha(pw, geometry)[0],
                           w.used_samples))
    energy, mean_p = ride_power(table, alpha, geometry.crank_length_mm)
    argmin_err = max(abs(wrap_deg(w.alpha_est_deg - w.alpha_est_argmin_deg)) for w in used)
    return EstimateResult(
        alpha, wrap_deg(psi_mean), geometry.beta_deg, delta, sigma, "paper", len(table), n_sel,
        rows, None, mean_p, energy, warnings, geometry,
        window_mean_deg=wrap_deg(psi_mean), window_std_deg=std,
        details={"windows_used": len(used), "argmin_vs_closed_form_deg": argmin_err})


def _robust(table: np.ndarray, geometry: Geometry, p: RobustParams,
            window_s: float) -> EstimateResult:
    _check_window(window_s)
    state = online.initial_state(p)
    state, rows, _ = online.advance(state, table, p)
    state, _ = online.step(state, table[:0], geometry, p)  # the branch rule, as online
    cur = online.current_alpha(state, geometry)
    if cur is None or rows.size < 3:
        raise NoUsableData(
            f"{rows.size} whole crank revolutions above {p.omega_min_rad_s} rad/s: "
            "nothing to estimate from")
    alpha, psi, delta, sigma = cur
    fit = state.fit
    warnings: list[str] = []
    if state.flip:
        warnings.append("mean F_T is negative on the centripetal branch: taking α + 180° "
                        "(check the accelerometer's or the gauges' sign convention)")
    n_rev = int(rows.size)
    cad = np.sqrt(rows["m2"]) * 60 / (2 * math.pi)
    spread = float(np.std(cad))
    if n_rev < p.min_revs:
        warnings.append(f"too little riding: {n_rev} whole crank revolutions")
    if not math.isfinite(sigma):
        sigma_out = None
        warnings.append("α cannot be determined from these data")
    else:
        sigma_out = sigma
        if sigma > p.sigma_warn_deg:
            prior_dominates = fit.var_b > 0.25 * p.bias_prior_g ** 2
            why = (f"the cadence hardly varies (std {spread:.1f} rpm), so the accelerometer "
                   "bias cannot be told from the centripetal term; "
                   f"assumed |bias| ≲ {1000 * p.bias_prior_g:.0f} mG"
                   if prior_dominates else "few or noisy revolutions")
            warnings.append(f"α poorly determined: σ = {sigma:.2f}° ({why})")
    rho_geo = _rho(alpha, geometry)
    if rho_geo > 0 and abs(fit.rho_m / rho_geo - 1) > 0.05 and sigma_out is not None \
            and sigma_out < 1.0:
        warnings.append(f"fitted radius {1000 * fit.rho_m:.1f} mm against {1000 * rho_geo:.1f} "
                        "mm from the geometry: check crank length and gyro scale")
    if state.jumps:
        t_j = ", ".join(f"{t:.0f} s" for t, _ in state.jumps)
        warnings.append(f"α changed during the recording (at {t_j}); the estimate uses the "
                        "data after the last change")
    used = int(rows["n_samples"].sum())
    # per-window table with the bias held at the fit's value
    z = rows["zr"] + 1j * rows["zi"]
    y = rows["ax_g"] + 1j * rows["ay_g"]
    t0 = float(table["t_s"][0])
    n_win = paper.n_windows(float(table["t_s"][-1]) - t0, window_s)
    wid = np.minimum(np.floor((rows["t_end_s"] - t0) / window_s).astype(np.int64), n_win - 1)
    wins = []
    flip = 180.0 if state.flip else 0.0
    for k in range(n_win):
        m = wid == k
        start = t0 + k * window_s
        end = min(start + window_s, float(table["t_s"][-1]))
        if m.sum() < 3:
            wins.append(Window(start, end, None, None, int(rows["n_samples"][m].sum())))
            continue
        pw = wrap_deg(window_psi_deg(z[m], y[m], fit.b) + flip)
        wins.append(Window(start, end, pw, correct_alpha(pw, geometry)[0],
                           int(rows["n_samples"][m].sum())))
    vals = np.array([w.alpha_est_deg for w in wins if w.alpha_est_deg is not None])
    wmean = wstd = None
    if vals.size:
        vals = psi + np.array([wrap_deg(v - psi) for v in vals])
        wmean = float(np.mean(vals))
        wstd = float(np.std(vals, ddof=1)) if vals.size > 1 else None
    energy, mean_p = ride_power(table, alpha, geometry.crank_length_mm)
    return EstimateResult(
        alpha, wrap_deg(psi), geometry.beta_deg, delta, sigma_out, "robust", len(table), used,
        wins, (fit.b.real, fit.b.imag), mean_p, energy, warnings, geometry,
        window_mean_deg=wmean, window_std_deg=wstd,
        details={"revolutions": n_rev, "rho_fit_mm": 1000 * fit.rho_m,
                 "rho_geometry_mm": 1000 * rho_geo, "cadence_std_rpm": spread,
                 "residual_mg": 1000 * math.sqrt(fit.s2), "jumps": list(state.jumps)})


def _rho(alpha_deg: float, g: Geometry) -> float:
    from .geometry import rho_m

    return rho_m(alpha_deg, g.beta_deg, g.crank_length_mm, g.imu_offset_mm)
