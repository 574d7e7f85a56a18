"""The online estimator: an explicit state and a step function (like
``scipy.signal.sosfilt(..., zi) -> (y, zf)``), plus a small class around them.

Memory is bounded whatever the ride length: the unfinished revolution, the
six sums of the regression (:class:`~.robust.Stats`), a fixed ring of recent
revolutions (to refit from a change point) and two force integrals for the
energy. With forgetting off the state after the whole ride gives exactly the
batch fit (``estimate(..., method="robust")`` runs this same step on the
whole table at once).

A change of α (a knock) shows as a mean shift of the per-revolution angle
innovation ``d_k = −Im(e_k·conj(ĉz_k))/|ĉz_k|²``; a two-sided CUSUM on it,
standardised by the residual σ, flags the jump. Then the fit restarts from
the change point with the old bias estimate as prior (the bias lives in the
IMU's axes and a knock does not change it), so a single cadence suffices to
re-determine α.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field, replace

import numpy as np

from pedalcal.protocol.messages import G_MPS2

from .geometry import Geometry, correct_alpha
from .revolutions import RevCarry, revolutions
from .robust import Fit, RobustParams, Stats, hac_factor, solve, solve_with_still
from .still import StillCarry, StillStats, still_blocks

DEG = math.pi / 180.0
_RING_COLS = 7  # zr, zi, yx, yy, noise weight, row index, weight in the fit (Huber too)


@dataclass(frozen=True)
class OnlineEstimate:
    """What the online estimator knows after a step.

    ``sigma_deg`` is None until the data determine α; ``power_w`` and
    ``cadence_rpm`` are means over the step's samples; ``energy_j`` and
    ``mean_power_w`` cover everything so far, with the current α (eq. 15);
    ``jump`` is True on the step that flagged a change of α.
    """

    t_device_s: float
    alpha_deg: float | None
    alpha_est_deg: float | None
    delta_deg: float | None
    sigma_deg: float | None
    revolutions: int
    accel_bias_g: tuple[float, float] | None
    power_w: float
    cadence_rpm: float
    energy_j: float
    mean_power_w: float
    jump: bool
    jumps: int


@dataclass
class OnlineState:
    """Everything the estimator carries between steps (copy-on-step: a step never
    mutates the state it is given)."""

    carry: RevCarry = field(default_factory=RevCarry)
    stats: Stats = field(default_factory=Stats)
    b0: complex = 0j
    lam_b: float = 1.0 / 0.05 ** 2
    fit: Fit | None = None
    rows_total: int = 0
    since_reset: int = 0
    #: (g+, g-, start+, start-) per jump size of the detector (RobustParams.jump_sizes)
    cusum: tuple[tuple[float, float, int, int], ...] = ()
    ring: np.ndarray = field(default_factory=lambda: np.zeros((0, _RING_COLS)))
    jumps: tuple[tuple[float, float], ...] = ()  # (t_device_s, ψ before) of each jump
    i_fb1: float = 0.0  # ∫ F_B1·ω dt, N·rad
    i_fb2: float = 0.0
    t_first_s: float = float("nan")
    t_last_s: float = float("nan")
    last_fb_t_s: float = float("nan")
    flip: bool = False  # branch rule: add 180° (mean F_T negative at ψ)
    still_carry: StillCarry = field(default_factory=StillCarry)
    still: StillStats = field(default_factory=StillStats)


def initial_state(params: RobustParams | None = None) -> OnlineState:
    """A fresh state for :func:`step`."""
    p = params or RobustParams()
    return OnlineState(lam_b=1.0 / p.bias_prior_g ** 2,
                       ring=np.full((p.ring_revs, _RING_COLS), np.nan))


def table_signals(chunk: np.ndarray, params: RobustParams):
    """Unit conversion of a TABLE_DTYPE chunk: ω rad/s, usable mask, forces in N."""
    omega = np.deg2rad(chunk["wz_dps"])
    ok = (chunk["flags"] == 0) & (omega > params.omega_min_rad_s)
    return omega, ok, chunk["fb1_kgf"] * G_MPS2, chunk["fb2_kgf"] * G_MPS2


def advance(state: OnlineState, chunk: np.ndarray, params: RobustParams | None = None
            ) -> tuple[OnlineState, np.ndarray, bool]:
    """Consume a chunk: revolutions, regression, change detection, force integrals.

    Returns the new state, the chunk's complete revolutions (REV_DTYPE) and
    whether a jump was flagged. :func:`step` adds the estimate on top.
    """
    p = params or RobustParams()
    st = replace(state, ring=state.ring.copy())
    if len(chunk) == 0:
        return st, np.zeros(0), False
    t = chunk["t_s"].astype(float)
    omega, ok, fb1, fb2 = table_signals(chunk, p)
    rows, st.carry = revolutions(t, omega, chunk["ax_g"], chunk["ay_g"], ok, state.carry,
                                 gap_s=p.gap_s,
                                 wxy2_dps2=chunk["wx_dps"] ** 2 + chunk["wy_dps"] ** 2)
    rows = rows[usable(rows, p)]
    still_rows = np.zeros(0)
    if p.use_still:
        a3 = (chunk["ax_g"], chunk["ay_g"], chunk["az_g"])
        w3 = (chunk["wx_dps"], chunk["wy_dps"], chunk["wz_dps"])
        still_rows, st.still_carry = still_blocks(t, a3, w3, chunk["flags"] == 0,
                                                  state.still_carry, gap_s=p.gap_s)

    # force integrals for the energy (eq. 15), rectangle rule backwards in time
    prev = np.empty_like(t)
    prev[0] = state.last_fb_t_s
    prev[1:] = t[:-1]
    with np.errstate(invalid="ignore"):
        dt = t - prev
        dt = np.where((dt > 0) & (dt <= p.gap_s), dt, 0.0)
    st.i_fb1 += float(np.sum(fb1 * omega * dt))
    st.i_fb2 += float(np.sum(fb2 * omega * dt))
    st.last_fb_t_s = float(t[-1])
    if math.isnan(st.t_first_s):
        st.t_first_s = float(t[0])
    st.t_last_s = float(t[-1])

    jumped = False
    if rows.size or still_rows.size:
        zr = rows["zr"].tolist()
        zi = rows["zi"].tolist()
        yx = rows["ax_g"].tolist()
        yy = rows["ay_g"].tolist()
        te = rows["t_end_s"].tolist()
        vib = rows["vib_g"].tolist()
        m2 = rows["m2"].tolist()
        # revolutions and still seconds in the order their last sample came: the same
        # order whatever the chunks, so the online fit after a ride is the batch fit
        t_still = still_rows["t_release_s"] if still_rows.size else np.zeros(0)
        k = j = 0
        while k < rows.size or j < still_rows.size:
            if j < still_rows.size and (k >= rows.size or t_still[j] <= te[k]):
                forget = math.exp(-1.0 / p.forget_revs) if p.forget_revs else 1.0
                st.still = st.still.add(still_rows[j:j + 1], forget=forget)
                st.fit = _solve(st, p, full=False)
                j += 1
                continue
            y, z = complex(yx[k], yy[k]), complex(zr[k], zi[k])
            jumped |= _add_row(st, z, y, te[k], p, noise_weight(p, vib[k], m2[k]))
            k += 1
        st.fit = _solve(st, p)  # with the full variances, once per step
    return st, rows, jumped


#: the crank rate at which a revolution's weight is v0²/(v0² + vib²) (about 86 rpm)
OMEGA_REF_RAD_S = 9.0


def noise_weight(p: RobustParams, vib_g: float, m2: float) -> float:
    """Weight of a revolution: the inverse of its mean's noise variance (relative).

    The noise of a revolution's mean is the noise level near the cadence
    divided by the revolution's duration: ``(v0² + vib²)·ω/2π``, vib the
    revolution's own high-frequency shaking (the second difference, which
    the smooth model of a revolution does not hold) and v0 what no shaking
    leaves (sensor noise, model misfit). A slow revolution averages longer,
    so it weighs more per revolution (``m2`` its mean ω², rad²/s²).
    """
    v0 = p.vib_floor_g
    if v0 <= 0:
        return 1.0
    rate = math.sqrt(m2) if m2 > 0 else OMEGA_REF_RAD_S
    return v0 * v0 / (v0 * v0 + vib_g * vib_g) * (OMEGA_REF_RAD_S / rate)


def _solve(st: OnlineState, p: RobustParams, full: bool = True) -> Fit | None:
    """The fit of the state's sums: with the still seconds' sphere when there are any.

    ``full`` False skips the sandwich and non-circular variances: revolution by
    revolution only the estimate and the normal matrix's variances are used
    (the same whatever the chunks), and the full fit comes at the end of a step.
    """
    if st.still.count:
        fit = solve_with_still(st.stats, st.still, st.b0, st.lam_b, p.bias_prior_g, full=full)
    else:
        fit = solve(st.stats, st.b0, st.lam_b, sandwich=full)
    if full and fit is not None and p.hac:
        # the revolutions are not independent where the noise carries over: the sandwich's
        # cross terms, from the recent revolutions of this fit (the ring)
        ring = st.ring[np.isfinite(st.ring[:, 5])]
        ring = ring[ring[:, 5] >= st.rows_total - st.since_reset]
        k = hac_factor(ring[:, 5], ring[:, 0] + 1j * ring[:, 1], ring[:, 2] + 1j * ring[:, 3],
                       ring[:, 4], fit)
        if k > 1.0:
            fit = replace(fit, var_c=fit.var_c * k)
    return fit


def usable(rows: np.ndarray, p: RobustParams) -> np.ndarray:
    """Revolutions the fit takes: the bike not turning, no hard acceleration."""
    return (rows["turn_dps"] <= p.turn_max_dps) & (np.abs(rows["zi"]) <= p.omega_dot_max)


def _add_row(st: OnlineState, z: complex, y: complex, t_end: float, p: RobustParams,
             w_noise: float = 1.0) -> bool:
    """One revolution into the state (mutates ``st``, a private copy). True on a jump.

    ``w_noise`` is the revolution's inverse relative noise variance (weighted
    least squares); residuals below are standardised with it.
    """
    jumped = False
    fit = st.fit
    idx = st.rows_total
    weight = w_noise
    if fit is not None and st.since_reset >= p.settle_revs and p.huber_k > 0:
        # Huber weight from the innovation against the fit so far (|e|² ~ 2·s²/w·χ²₂)
        r = abs(y - fit.b - fit.c * z) * math.sqrt(w_noise / (2.0 * fit.s2)) \
            if fit.s2 > 0 else 0.0
        weight *= min(1.0, p.huber_k / r) if r > 0 else 1.0
    if fit is not None and st.since_reset >= p.settle_revs:
        cz = fit.c * z
        acz2 = abs(cz) ** 2
        mu = p.jump_min_deg * DEG
        pred = _pred_sd_rad(st, fit, z, acz2) if acz2 > 0 else math.inf
        if pred < mu / 4:
            # CUSUM of the angle innovation d, in log-likelihood ratio for a shift of mu.
            # The fit's own error at this z (pred) is a persistent offset of d: it widens
            # the reference, so the fit's uncertainty alone cannot raise a flag.
            e = y - fit.b - cz
            d = -(e * cz.conjugate()).imag / acz2  # angle innovation, rad
            sd = math.sqrt(fit.s2_across / (acz2 * w_noise))  # its noise: across c only
            if sd > 0:
                u = max(-p.cusum_clip, min(d / sd, p.cusum_clip))  # one wild revolution: no jump
                sums = st.cusum or ((0.0, 0.0, idx, idx),) * len(p.jump_sizes)
                new, start = [], None
                for scale, (gp, gn, sp, sn) in zip(p.jump_sizes, sums, strict=True):
                    m = scale * mu
                    lam, ref = m / sd, (0.5 * m + 2.0 * pred) / sd
                    gp = max(0.0, gp + lam * (u - ref))
                    gn = max(0.0, gn + lam * (-u - ref))
                    sp = idx + 1 if gp == 0.0 else sp
                    sn = idx + 1 if gn == 0.0 else sn
                    new.append((gp, gn, sp, sn))
                    if start is None and max(gp, gn) > p.cusum_h:
                        start = sp if gp > p.cusum_h else sn
                st.cusum = tuple(new)
                if start is not None:
                    _ring_put(st, z, y, t_end, idx, w_noise, 0.0)
                    st.rows_total += 1
                    _restart(st, start, t_end, p)
                    return True
    forget = math.exp(-1.0 / p.forget_revs) if p.forget_revs else 1.0
    st.stats = st.stats.add(z, y, forget, weight)
    _ring_put(st, z, y, t_end, idx, w_noise, weight)
    st.rows_total += 1
    st.since_reset += 1
    st.fit = _solve(st, p, full=False)
    return jumped


def _pred_sd_rad(st: OnlineState, fit: Fit, z: complex, acz2: float) -> float:
    """1σ of the fit's prediction ``b + c·z`` across ``c·z``, as an angle (rad).

    From the revolutions' normal matrix with the bias prior (still poses left
    out: an upper bound). Where the data confound b with c (little cadence
    spread) ψ is uncertain but the prediction at the usual z is not. ``acz2``
    is |c·z|² (> 0).
    """
    s = st.stats
    nn = s.n + fit.s2 * st.lam_b
    det = nn * s.s_zz - abs(s.s_z) ** 2
    if det <= 0:
        return math.inf
    q = (s.s_zz - 2.0 * (z * s.s_z.conjugate()).real + nn * abs(z) ** 2) / det
    return math.sqrt(max(fit.s2_across * q, 0.0) / acz2)


def _ring_put(st: OnlineState, z: complex, y: complex, t_end: float, idx: int,
              weight: float = 1.0, used: float = 1.0) -> None:
    cap = st.ring.shape[0]
    if cap:
        st.ring[idx % cap] = (z.real, z.imag, y.real, y.imag, weight, idx, used)


def _restart(st: OnlineState, start_idx: int, t_end: float, p: RobustParams) -> None:
    """A change of α from revolution ``start_idx`` on: refit from there, bias as prior."""
    ring = st.ring[np.isfinite(st.ring[:, 5])]
    ring = ring[np.argsort(ring[:, 5])]
    ring = ring[ring[:, 5] >= start_idx]
    # the bias as it stood before the change, with its full (residual-weighted)
    # variance: the prior of the refit. The revolutions since the change point went
    # into the old sums with the old α and pulled b (a late flag, a rough road): take
    # them out again (exact without forgetting; the ring holds the weights used).
    if not p.forget_revs and len(ring) and ring[0, 5] == start_idx:
        fitted = ring[ring[:, 6] > 0]  # the flagging revolution never went in
        z = fitted[:, 0] + 1j * fitted[:, 1]
        y = fitted[:, 2] + 1j * fitted[:, 3]
        st.stats = st.stats.minus(Stats.from_rows(z, y, fitted[:, 6]))
    old = _solve(st, p) or st.fit
    st.jumps = (st.jumps + ((t_end, old.psi_deg),))[-16:]
    st.b0 = old.b
    st.lam_b = 1.0 / max(old.var_b, 1e-12)
    st.stats = Stats()
    st.cusum = ()
    forget = math.exp(-1.0 / p.forget_revs) if p.forget_revs else 1.0
    for zr, zi, yx, yy, w, _, _ in ring.tolist():
        st.stats = st.stats.add(complex(zr, zi), complex(yx, yy), forget, w)
    st.since_reset = int(len(ring))
    st.fit = _solve(st, p, full=False)


def current_alpha(st: OnlineState, geometry: Geometry) -> tuple[float, float, float, float] | None:
    """(α, ψ, δ, σ_α) in degrees from the state's fit, or None (σ may be inf)."""
    fit = st.fit
    if fit is None:
        return None
    psi = fit.psi_deg + (180.0 if st.flip else 0.0)
    alpha, delta = correct_alpha(psi, geometry)
    # dα/dψ = 1/(1 − dδ/dα) (eq. 10 differentiated), by a small step
    a2, _ = correct_alpha(psi + 1e-3, geometry)
    gain = abs(cmath.phase(cmath.exp(1j * math.radians(a2 - alpha)))) / math.radians(1e-3)
    if fit.n < 3:  # no residuals yet: σ unknown
        return alpha, psi, delta, math.inf
    return alpha, psi, delta, fit.sigma_psi_deg * gain


def energy_from_state(st: OnlineState, alpha_deg: float, crank_length_mm: float) -> float:
    """Energy so far with ``alpha_deg`` (eqs. 1, 3, 15): 2R(sin α·∫F_B1 ω + cos α·∫F_B2 ω)."""
    a = math.radians(alpha_deg)
    return 2e-3 * crank_length_mm * (math.sin(a) * st.i_fb1 + math.cos(a) * st.i_fb2)


def step(state: OnlineState, chunk: np.ndarray, geometry: Geometry,
         params: RobustParams | None = None) -> tuple[OnlineState, OnlineEstimate]:
    """Feed one chunk of the interchange table; get the new state and estimate.

    Parameters
    ----------
    state : OnlineState
        From :func:`initial_state` or the previous step (not modified).
    chunk : ndarray, shape (n,), dtype TABLE_DTYPE
        The next samples in device-time order (any length, also 0 or 1).
    geometry : Geometry
    params : RobustParams, optional

    Returns
    -------
    state : OnlineState
    estimate : OnlineEstimate
    """
    p = params or RobustParams()
    st, _, jumped = advance(state, chunk, p)
    cur = current_alpha(st, geometry)
    if cur is not None and st.fit is not None and st.fit.n >= p.min_revs:
        # branch rule (spec/estimator.md): the rider drives the crank, mean F_T > 0
        e = energy_from_state(st, cur[0], geometry.crank_length_mm)
        if e < 0 and abs(e) > 1.0:
            st.flip = not st.flip
            cur = current_alpha(st, geometry)
    return st, make_estimate(st, chunk, cur, geometry, jumped)


def make_estimate(st: OnlineState, chunk: np.ndarray, cur, geometry: Geometry,
                  jumped: bool) -> OnlineEstimate:
    """The public summary of a state after a chunk."""
    omega = np.deg2rad(chunk["wz_dps"]) if len(chunk) else np.zeros(0)
    cad = float(np.mean(omega)) * 60 / (2 * math.pi) if omega.size else 0.0
    if cur is None:
        alpha = psi = delta = sigma = None
        p_w = energy = mean_p = 0.0
        bias = None
    else:
        alpha, psi, delta, sigma = cur
        sigma = sigma if math.isfinite(sigma) else None
        f_t = (np.sin(math.radians(alpha)) * chunk["fb1_kgf"]
               + np.cos(math.radians(alpha)) * chunk["fb2_kgf"]) * G_MPS2
        p_w = float(np.mean(2 * f_t * omega * geometry.crank_length_mm * 1e-3)) if omega.size \
            else 0.0
        energy = energy_from_state(st, alpha, geometry.crank_length_mm)
        span = st.t_last_s - st.t_first_s
        mean_p = energy / span if span > 0 else 0.0
        bias = (st.fit.b.real, st.fit.b.imag)
    t_dev = st.t_last_s if not math.isnan(st.t_last_s) else 0.0
    return OnlineEstimate(t_dev, alpha, psi, delta, sigma, int(st.rows_total), bias, p_w, cad,
                          energy, mean_p, bool(jumped), len(st.jumps))


class OnlineEstimator:
    """Convenience wrapper: keeps the state, ``update(chunk) -> OnlineEstimate``.

    Parameters
    ----------
    geometry : Geometry
        β, R, r (changeable later with :meth:`set_geometry`, e.g. from a
        CALIBRATION message; only the correction of eq. 10 depends on it).
    params : RobustParams, optional
    """

    def __init__(self, geometry: Geometry, params: RobustParams | None = None) -> None:
        self.geometry = geometry
        self.params = params or RobustParams()
        self.state = initial_state(self.params)
        self.latest: OnlineEstimate | None = None

    def set_geometry(self, geometry: Geometry) -> None:
        self.geometry = geometry

    def update(self, chunk: np.ndarray) -> OnlineEstimate:
        """Feed samples (TABLE_DTYPE); returns the estimate after them."""
        self.state, self.latest = step(self.state, chunk, self.geometry, self.params)
        return self.latest
