"""The robust method: a least-squares fit across whole crank revolutions.

Per revolution k, the angle-weighted mean specific force in IMU axes is
(spec/estimator.md, with gravity cancelled by the whole revolution)::

    ā_k = b + (ρ/g)·e^{−iψ}·(−m2_k + i·m1_k)        (complex: x + i·y, in G)

with ``m2 = mean ω²``, ``m1 = mean ω̇``, ``b`` the accelerometer bias and
``ψ = α + β − δ`` the paper's α_est (eqs. 8–10). Writing ``z_k = −m2_k + i·m1_k``
and ``c = (ρ/g)·e^{−iψ}``, the model ``ā = b + c·z`` is linear in the two
complex unknowns; revolutions at different cadence separate b from c.
A gyro scale error multiplies ω² by (1+s)²: it changes |c|, not its angle.

Everything the fit needs is a fixed set of sums (:class:`Stats`: six for the
estimate, 27 more for the residual-weighted covariance), so the online
estimator keeps bounded memory and gives the batch answer on the same data.
A weak prior on b (``bias_prior_g``, the part's specification) keeps the
answer defined when the cadence never changes, with the large σ that goes
with it.

The noise of a revolution's mean is not circular: road vibration is mostly
vertical, and with revolutions cut at the dead centres
(:func:`.revolutions.next_length_rad`) less of it lies across the crank (where
it moves ψ) than along it. σ of ψ therefore comes from the residuals' spread
*across* c, not from their mean square: the sums hold the pseudo-moments
(``Σ w·y²`` ...) as well, and the variance of c is taken in real form from
``E|e|²`` and ``E[e²]`` (a widely-linear covariance). Where the noise carries
over from one revolution to the next, :func:`hac_factor` widens that variance
by the residuals' own correlation across revolutions (Newey–West).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field

import numpy as np

from pedalcal.protocol.messages import G_MPS2

G_DEFAULT_S2 = 0.01 ** 2  # starting residual variance, G²


@dataclass(frozen=True)
class RobustParams:
    """Settings of the robust and online estimators (defaults in brackets).

    omega_min_rad_s : slowest crank rate kept in a revolution [3 rad/s ≈ 29 rpm]
    gap_s : a longer step in device time breaks the revolution [0.05 s]
    turn_max_dps : revolutions with a larger rms rate about IMU x, y are left out:
        the bike is turning (its yaw leaks into the gyro z) or rocking [5 °/s]
    omega_dot_max : revolutions with a larger mean |ω̇| are left out: hard
        accelerations come with a fast-changing bike acceleration [2 rad/s²]
    bias_prior_g : 1σ of the accelerometer bias assumed before any data [0.05 G]
    forget_revs : time constant of exponential forgetting, revolutions [None: off]
    jump_min_deg : smallest change of α the detector is tuned to [1°]
    jump_sizes : the CUSUMs run side by side, one per jump of this many ``jump_min_deg``
        [(1, 2): a CUSUM tuned to a jump finds it fastest; a knock of 2° under
        heavy road noise gets its own]
    cusum_h : CUSUM threshold (each), as the log-likelihood ratio of its jump against
        none [20; on 192 simulated 20-minute rides over all four surfaces 10 had a
        false flag at 8, none at 14 or 20]
    cusum_clip : a revolution's angle innovation is clipped at this many σ [4]: one
        wild revolution is no jump
    settle_revs : revolutions after a start or reset before detection runs [60]
    ring_revs : recent revolutions kept to refit from a change point [1024]
    vib_floor_g : revolutions are weighted by v0²/(v0² + vib²)·(ω_ref/ω), vib the rms
        high-frequency noise of the revolution (road vibration grows with speed),
        ω its rate (a longer revolution averages more) [0.01 G; 0 turns it off]
    huber_k : revolutions whose residual exceeds this many σ get weight k/|r|
        (a road bump, a sudden change of the bike's acceleration) [2.5]
    min_revs : fewer revolutions than this gives a warning [30]
    sigma_warn_deg : a larger σ gives a warning [0.5°]
    use_still : the accelerometer's sphere at still seconds joins the fit
        (:mod:`.still`) [True]
    hac : σ of α includes the correlation of successive revolutions' noise
        (:func:`hac_factor`, from the recent revolutions) [True]
    """

    omega_min_rad_s: float = 3.0
    gap_s: float = 0.05
    turn_max_dps: float = 5.0
    omega_dot_max: float = 2.0
    bias_prior_g: float = 0.05
    forget_revs: float | None = None
    jump_min_deg: float = 1.0
    jump_sizes: tuple[float, ...] = (1.0, 2.0)
    cusum_h: float = 20.0
    cusum_clip: float = 4.0
    settle_revs: int = 60
    ring_revs: int = 1024
    vib_floor_g: float = 0.01
    huber_k: float = 2.5
    min_revs: int = 30
    sigma_warn_deg: float = 0.5
    use_still: bool = True
    hac: bool = True


@dataclass(frozen=True)
class Stats:
    """Sufficient statistics of the per-revolution regression (weighted counts)."""

    n: float = 0.0
    s_z: complex = 0j
    s_zz: float = 0.0
    s_y: complex = 0j
    s_zy: complex = 0j  # Σ conj(z)·y
    s_yy: float = 0.0
    count: float = 0.0  # revolutions (forgotten like the rest), for the degrees of freedom
    #: Σ w²·f_i·g_j, f = (1, z, |z|²), g = _sandwich_terms(z, y): with them the
    #: residual-weighted "sandwich" covariance is known for any (b, c) at the end
    q: np.ndarray = field(default_factory=lambda: np.zeros((3, 9), dtype=complex))
    #: pseudo-moments Σw·(y², z·y, z²), for E[e²]: how far the residuals are from circular
    s_y2: complex = 0j
    s_zy2: complex = 0j
    s_z2: complex = 0j
    #: Σ w²·h_i·p_j, h = (1, z̄, z̄²), p = _pseudo_terms(z, y): the sandwich's E[e²] part
    q2: np.ndarray = field(default_factory=lambda: np.zeros((3, 6), dtype=complex))

    def add(self, z: complex, y: complex, forget: float = 1.0, weight: float = 1.0) -> Stats:
        """Forget by ``forget`` then add one revolution with ``weight``."""
        f, w = forget, weight
        zc = z.conjugate()
        dq = (w * w) * np.outer((1.0, z, abs(z) ** 2), _sandwich_terms(z, y))
        dq2 = (w * w) * np.outer((1.0, zc, zc * zc), _pseudo_terms(z, y))
        if f == 1.0:  # no forgetting (the batch fit): 1.0·q is q
            q, q2 = self.q + dq, self.q2 + dq2
        else:
            q, q2 = f * self.q + dq, f * self.q2 + dq2
        return Stats(f * self.n + w, f * self.s_z + w * z, f * self.s_zz + w * abs(z) ** 2,
                     f * self.s_y + w * y, f * self.s_zy + w * zc * y,
                     f * self.s_yy + w * abs(y) ** 2, f * self.count + 1.0, q,
                     f * self.s_y2 + w * y * y, f * self.s_zy2 + w * z * y,
                     f * self.s_z2 + w * z * z, q2)

    def minus(self, other: Stats) -> Stats:
        """These sums without ``other``'s revolutions (both unforgotten)."""
        return Stats(self.n - other.n, self.s_z - other.s_z, self.s_zz - other.s_zz,
                     self.s_y - other.s_y, self.s_zy - other.s_zy, self.s_yy - other.s_yy,
                     self.count - other.count, self.q - other.q, self.s_y2 - other.s_y2,
                     self.s_zy2 - other.s_zy2, self.s_z2 - other.s_z2, self.q2 - other.q2)

    @staticmethod
    def from_rows(z: np.ndarray, y: np.ndarray, w: np.ndarray | None = None) -> Stats:
        """Sums over arrays of revolutions (no forgetting; weights ``w``, default 1)."""
        w = np.ones(z.shape) if w is None else np.asarray(w, float)
        fz = np.vstack((np.ones_like(z), z, np.abs(z) ** 2)) * w * w
        g = np.vstack([_sandwich_terms(zz, yy) for zz, yy in zip(z, y, strict=True)]) \
            if z.size else np.zeros((0, 9))
        zc = np.conj(z)
        hz = np.vstack((np.ones_like(z), zc, zc * zc)) * w * w
        g2 = np.vstack([_pseudo_terms(zz, yy) for zz, yy in zip(z, y, strict=True)]) \
            if z.size else np.zeros((0, 6))
        return Stats(float(w.sum()), complex(np.sum(w * z)), float(np.sum(w * np.abs(z) ** 2)),
                     complex(np.sum(w * y)), complex(np.sum(w * zc * y)),
                     float(np.sum(w * np.abs(y) ** 2)), float(z.size), fz @ g,
                     complex(np.sum(w * y * y)), complex(np.sum(w * z * y)),
                     complex(np.sum(w * z * z)), hz @ g2)

    def pseudo_rss(self, b: complex, c: complex) -> complex:
        """Σ w·e², e = y − b − c·z (complex square, not |e|²)."""
        return (self.s_y2 - 2.0 * b * self.s_y - 2.0 * c * self.s_zy2 + b * b * self.n
                + 2.0 * b * c * self.s_z + c * c * self.s_z2)


def _pseudo_terms(z: complex, y: complex) -> np.ndarray:
    """The pieces of (y − b − c·z)²: coefficients (1, −2b, −2c, b², 2bc, c²)."""
    return np.array((y * y, y, y * z, 1.0, z, z * z), dtype=complex)


def _pseudo_coef(b: complex, c: complex) -> np.ndarray:
    return np.array((1.0, -2.0 * b, -2.0 * c, b * b, 2.0 * b * c, c * c), dtype=complex)


def _abs_coef(b: complex, c: complex) -> np.ndarray:
    """Coefficients of _sandwich_terms for |e|²."""
    bc = b.conjugate()
    return np.array((1.0, abs(b) ** 2, abs(c) ** 2, -b, -bc, -c, -c.conjugate(), bc * c,
                     b * c.conjugate()), dtype=complex)


def real_cov(gamma: np.ndarray, pseudo: np.ndarray) -> np.ndarray:
    """Real covariance of (Re u, Im u) from E[u·uᴴ] and E[u·uᵀ] of a complex vector u.

    For u of length k the result is (2k, 2k), ordered (Re u_1 .. Re u_k, Im u_1 .. Im u_k).
    """
    top = np.hstack((0.5 * (gamma + pseudo).real, 0.5 * (pseudo - gamma).imag))
    bottom = np.hstack((0.5 * (pseudo - gamma).imag.T, 0.5 * (gamma - pseudo).real))
    return np.vstack((top, bottom))


def across(gamma_c: float, pseudo_c: complex, c: complex) -> float:
    """Variance of δc across c's direction (what ψ feels), from E|δc|² and E[δc²]."""
    ac2 = abs(c) ** 2
    if ac2 == 0:
        return 0.5 * gamma_c
    return 0.5 * (gamma_c - (pseudo_c * c.conjugate() ** 2).real / ac2)


def _sandwich_terms(z: complex, y: complex) -> np.ndarray:
    """The pieces of |y − b − c·z|² (see :func:`sandwich_var`)."""
    yc, zc = y.conjugate(), z.conjugate()
    return np.array((abs(y) ** 2, 1.0, abs(z) ** 2, yc, y, yc * z, y * zc, z, zc),
                    dtype=complex)


def _meats(st: Stats, b: complex, c: complex) -> tuple[np.ndarray, np.ndarray]:
    """Σ w²|e|²·AᴴA and Σ w²e²·Aᴴ(Aᴴ)ᵀ, A = [1, z]: the residual-weighted meat (2×2 each)."""
    e00, e01, e11 = st.q @ _abs_coef(b, c)
    gamma = np.array([[e00.real, e01], [np.conj(e01), e11.real]], dtype=complex)
    p0, p1, p2 = st.q2 @ _pseudo_coef(b, c)
    return gamma, np.array([[p0, p1], [p1, p2]], dtype=complex)


def _model_meats(st: Stats, s2: float, pseudo: complex, nn: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The meats the pooled noise implies: E|e|² = 2·s2 and E[e²] = ``pseudo`` per unit weight.

    The prior's pseudo-revolutions (``nn − n`` of them) are circular.
    """
    gamma = 2.0 * s2 * np.array([[nn, st.s_z], [st.s_z.conjugate(), st.s_zz]], dtype=complex)
    szc = st.s_z.conjugate()
    return gamma, pseudo * np.array([[st.n, szc], [szc, st.s_z2.conjugate()]], dtype=complex)


def sandwich_var(st: Stats, b: complex, c: complex, nn: float) -> tuple[float, float]:
    """Residual-weighted (heteroscedasticity-robust) variances of b and c.

    ``Var = H⁻¹·(Σ w²·e·eᵀ ⊗ AᴴA)·H⁻¹`` with A = [1, z], in widely-linear form
    (the residuals need not be circular), from the sums in ``st.q`` and
    ``st.q2``; ``nn`` is n plus the prior's pseudo-revolutions. Returns the
    mean per-component variance of b and the variance of c across its own
    direction. A small-sample factor count/(count − 2) is included.
    """
    gamma, pseudo = _meats(st, b, c)
    g_x, p_x = _through(st, nn, gamma, pseudo)
    m = st.count if st.count > 0 else st.n
    k = m / (m - 2.0) if m > 2 else 1.0
    return 0.5 * k * float(g_x[0, 0].real), k * across(float(g_x[1, 1].real), p_x[1, 1], c)


def _through(st: Stats, nn: float, gamma: np.ndarray, pseudo: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """E[δx·δxᴴ] and E[δx·δxᵀ] of δx = H⁻¹·u, from those of u."""
    h = np.array([[nn, st.s_z], [st.s_z.conjugate(), st.s_zz]], dtype=complex)
    hi = np.linalg.inv(h)
    return hi @ gamma @ hi.conj().T, hi @ pseudo @ hi.T


@dataclass(frozen=True)
class Fit:
    """Solution of the regression.

    b, c : complex, G and G/(rad/s)²; s2 : residual variance per axis of a
    revolution of unit weight, G²; var_b : mean variance of b's two
    components; var_c : variance of c across its own direction (what ψ feels);
    n : revolutions; s2_t : the residual variance across c (≤ 2·s2), G²;
    var_b_model, var_c_model : the same from the normal matrix alone (no
    sandwich; c with the pooled spread across c, b with the mean square: cheap,
    for the decisions taken revolution by revolution).
    """

    b: complex
    c: complex
    s2: float
    var_b: float
    var_c: float
    n: float
    s2_t: float | None = None
    var_b_model: float | None = None
    var_c_model: float | None = None
    #: ψ's sensitivity to each revolution's score: δψ = Σ_k γ·u_k, u_k the real form
    #: (Re w·e, Re w·z̄·e, Im w·e, Im w·z̄·e) of its residual e (up to one common scale);
    #: for the correlation of the revolutions' noise (:func:`hac_factor`). Full fits only.
    gamma: tuple[float, float, float, float] | None = None

    @property
    def sigma_psi_model_deg(self) -> float:
        """1σ of ψ from the normal matrix alone, degrees (see ``var_c_model``)."""
        ac = abs(self.c)
        v = self.var_c if self.var_c_model is None else self.var_c_model
        return math.degrees(math.sqrt(v) / ac) if ac > 0 else math.inf

    @property
    def s2_across(self) -> float:
        """Residual variance of a revolution of unit weight across c, G²."""
        return self.s2 if self.s2_t is None else self.s2_t

    @property
    def psi_deg(self) -> float:
        """ψ = α_est = −arg(c), degrees."""
        return math.degrees(-cmath.phase(self.c))

    @property
    def sigma_psi_deg(self) -> float:
        """1σ of ψ from the residuals, degrees (inf when c is 0)."""
        ac = abs(self.c)
        return math.degrees(math.sqrt(self.var_c) / ac) if ac > 0 else math.inf

    @property
    def rho_m(self) -> float:
        """|c|·g: the radius the fit sees, metres (a gyro scale error shows here)."""
        return abs(self.c) * G_MPS2


def solve(st: Stats, b0: complex = 0j, lam_b: float = 1.0 / 0.05 ** 2,
          iterations: int = 2, sandwich: bool = True) -> Fit | None:
    """Least squares of ``ā = b + c·z`` with the prior ``b ~ N(b0, 1/lam_b)`` per axis.

    Parameters
    ----------
    st : Stats
    b0 : complex
        Prior mean of the bias, G.
    lam_b : float
        Prior information on each component of b, 1/G².

    sandwich : bool
        False: only the estimate and the normal matrix's (circular) variances,
        ``var_b = var_b_model`` and ``var_c = var_c_model``.

    Returns
    -------
    Fit or None (no revolutions).
    """
    n = st.n
    if n <= 0:
        return None
    dof = 2.0 * (st.count if st.count > 0 else n) - 4.0
    s2 = G_DEFAULT_S2
    for _ in range(max(1, iterations)):
        lp = s2 * lam_b  # the prior as pseudo-revolutions
        nn = n + lp
        rhs_b = st.s_y + lp * b0
        det = nn * st.s_zz - abs(st.s_z) ** 2
        if det <= 0:
            return None
        c = (nn * st.s_zy - st.s_z.conjugate() * rhs_b) / det
        b = (st.s_zz * rhs_b - st.s_z * st.s_zy) / det
        rss = (st.s_yy - 2.0 * (b * st.s_y.conjugate()).real
               - 2.0 * (c * st.s_zy.conjugate()).real + n * abs(b) ** 2
               + 2.0 * (b.conjugate() * c * st.s_z).real + abs(c) ** 2 * st.s_zz)
        if dof > 0:
            s2 = max(rss / dof, 1e-14)
    count = st.count if st.count > 0 else n
    pseudo, s2_t = _pseudo_var(st, b, c, s2, count)
    # the normal matrix's variances; across c the residuals' own spread across c (s2_t)
    vb_model, vc_model = s2 * st.s_zz / det, s2_t * nn / det
    if not sandwich:
        return Fit(b, c, s2, vb_model, vc_model, count, s2_t, vb_model, vc_model)
    # model-based: the pooled (non-circular) noise through the fit
    g_x, p_x = _through(st, nn, *_model_meats(st, s2, pseudo, nn))
    var_b = 0.5 * float(g_x[0, 0].real)
    var_c = across(float(g_x[1, 1].real), p_x[1, 1], c)
    if count > 4:
        # the larger of the model-based and the residual-weighted variance: revolutions
        # are not equally noisy, and the weights are only estimates of that
        vb, vc = sandwich_var(st, b, c, nn)
        var_b, var_c = max(var_b, vb), max(var_c, vc)
    # γ = H⁻¹·∇ψ in real form (H the complex normal matrix with the prior)
    hi = np.linalg.inv(np.array([[nn, st.s_z], [st.s_z.conjugate(), st.s_zz]], dtype=complex))
    m_inv = np.block([[hi.real, -hi.imag], [hi.imag, hi.real]])
    return Fit(b, c, s2, var_b, var_c, count, s2_t, vb_model, vc_model, _gamma(m_inv, c))


def _gamma(cov4: np.ndarray, c: complex) -> tuple[float, float, float, float] | None:
    """γ = cov·∇ψ on (b_x, c_x, b_y, c_y), ψ = −arg c; None when c is 0."""
    ac2 = abs(c) ** 2
    if ac2 == 0:
        return None
    grad = np.array((0.0, c.imag / ac2, 0.0, -c.real / ac2))
    return tuple((cov4 @ grad).tolist())


def _pseudo_var(st: Stats, b: complex, c: complex, s2: float, count: float
                ) -> tuple[complex, float]:
    """E[e²] per unit weight, and the residual variance across c (both pooled), G²."""
    if count <= 2:
        return 0j, s2
    pseudo = st.pseudo_rss(b, c) / (count - 2.0)
    # |E[e²]| ≤ E|e|² = 2·s2 (a sample can exceed it by noise: clip)
    if abs(pseudo) > 2.0 * s2:
        pseudo *= 2.0 * s2 / abs(pseudo)
    ac2 = abs(c) ** 2
    s2_t = s2 - 0.5 * (pseudo * c.conjugate() ** 2).real / ac2 if ac2 > 0 else s2
    return pseudo, max(s2_t, 1e-14)


def window_psi_deg(z: np.ndarray, y: np.ndarray, b: complex) -> float:
    """ψ of a subset of revolutions with the bias held at ``b``, degrees."""
    c = complex(np.sum(np.conj(z) * (y - b)) / np.sum(np.abs(z) ** 2))
    return math.degrees(-cmath.phase(c))


def solve_with_still(st: Stats, still, b0: complex = 0j, lam_b: float = 1.0 / 0.05 ** 2,
                     bz_prior_g: float = 0.05, iterations: int = 2, full: bool = True
                     ) -> Fit | None:
    """:func:`solve` with the still seconds' sphere rows (:mod:`.still`) in the same fit.

    Real unknowns ``(b_x, b_y, c_x, c_y, b_z, K)``: the revolutions' rows
    ``ā = b + c·z`` (weighted by 1/s², s² their residual variance) and the
    sphere rows ``2a·b + K = |a|²`` (weighted by their own noise), with the
    prior on b in the plane and ``b_z ~ N(0, bz_prior_g²)``. The variance of
    c is the larger of the model-based one and the residual-weighted sandwich
    of the revolutions' part, both widely linear (the residuals' spread across
    c, not their mean square); ``var_c`` is the variance across c's direction
    (what ψ feels), ``var_b`` the mean of b's two in-plane variances. With
    ``full`` False only the normal matrix's variances (``var_*_model``).
    """
    n = st.n
    count = st.count if st.count > 0 else n
    if n <= 0 and still.count == 0:
        return None
    if not full and n > 0:
        return _still_model_fit(st, still, b0, lam_b, bz_prior_g, iterations)
    # the revolutions' residual variance and their residuals for the sandwich come from
    # their own fit: where still seconds pull b a little, the revolutions' residuals
    # would otherwise count that pull as noise
    own = solve(st, b0, lam_b, iterations, sandwich=False) if n > 0 else None
    s2 = own.s2 if own is not None else G_DEFAULT_S2
    lam_z = 1.0 / bz_prior_g ** 2
    h = np.array([[n, st.s_z], [st.s_z.conjugate(), st.s_zz]], dtype=complex) / s2
    g = np.array([st.s_y, st.s_zy], dtype=complex) / s2
    # order (b_x, c_x, b_y, c_y) for the complex part, then b_z, K
    m = np.zeros((6, 6))
    m[:2, :2] = m[2:4, 2:4] = h.real
    m[:2, 2:4] = -h.imag
    m[2:4, :2] = h.imag
    rhs = np.zeros(6)
    rhs[:4] = np.r_[g.real, g.imag]
    m[0, 0] += lam_b
    m[2, 2] += lam_b
    rhs[0] += lam_b * b0.real
    rhs[2] += lam_b * b0.imag
    m[4, 4] += lam_z
    # sphere rows on (b_x, b_y, b_z, K) = indices (0, 2, 4, 5)
    idx = [0, 2, 4, 5]
    m[np.ix_(idx, idx)] += still.rr
    rhs[idx] += still.ry
    if still.count == 0:
        m[5, 5] += 1.0  # K unseen: decoupled
    if n <= 0:
        m[1, 1] += 1.0  # no revolution yet: c unseen (b from the still seconds alone)
        m[3, 3] += 1.0
    try:
        cov = np.linalg.inv(m)
    except np.linalg.LinAlgError:
        return None
    x = cov @ rhs
    b = complex(x[0], x[2])
    c = complex(x[1], x[3])
    # across c's direction: δψ = (δc_x·c_y − δc_y·c_x)/|c|² (times |c|² to get a variance of c)
    grad = np.zeros(6)
    ac2 = abs(c) ** 2
    if ac2 > 0:
        grad[1], grad[3] = c.imag / math.sqrt(ac2), -c.real / math.sqrt(ac2)
    vb_model = 0.5 * float(cov[0, 0] + cov[2, 2])
    s2_t = s2
    if own is not None:
        pseudo, s2_t = _pseudo_var(st, own.b, own.c, s2, count)
    vc_model = float(grad @ cov @ grad) * (s2_t / s2)  # across c: the residuals' spread there
    if not full:
        return Fit(b, c, s2, vb_model, vc_model, count, s2_t, vb_model, vc_model)
    h0 = h * s2  # the revolutions' normal matrix, unscaled
    hblock = np.zeros((4, 4))  # the revolutions' block of m
    hblock[:2, :2] = hblock[2:, 2:] = h.real
    hblock[:2, 2:] = -h.imag
    hblock[2:, :2] = h.imag

    def through(gamma: np.ndarray, pseudo: np.ndarray) -> np.ndarray:
        """cov·meat·cov with the revolutions' part of the meat from E[u·uᴴ], E[u·uᵀ]."""
        meat = m.copy()
        meat[:4, :4] += real_cov(gamma, pseudo) / s2 ** 2 - hblock
        return cov @ meat @ cov

    if own is not None:
        # model-based, with the pooled residuals' shape (not circular: see the module notes)
        szc = st.s_z.conjugate()
        v = through(2.0 * s2 * h0, pseudo * np.array([[n, szc], [szc, st.s_z2.conjugate()]]))
    else:
        v = cov
    var_c = float(grad @ v @ grad)
    var_b = 0.5 * float(v[0, 0] + v[2, 2])
    if count > 4 and own is not None:
        # sandwich of the revolutions' part: their meat from their own residual sums
        sand = through(*_meats(st, own.b, own.c))
        kf = count / (count - 2.0) if count > 2 else 1.0
        var_c = max(var_c, kf * float(grad @ sand @ grad))
        var_b = max(var_b, kf * 0.5 * float(sand[0, 0] + sand[2, 2]))
    # the revolutions' scores enter m's right-hand side divided by s2: γ for scores u_k
    return Fit(b, c, s2, var_b, var_c, count, s2_t, vb_model, vc_model,
               _gamma(cov[:4, :4] / s2, c))


def _still_model_fit(st: Stats, still, b0: complex, lam_b: float, bz_prior_g: float,
                     iterations: int) -> Fit | None:
    """:func:`solve_with_still` with ``full`` False, from a 4×4 system instead of the 6×6.

    The unknowns only the sphere rows see, (b_z, K), are eliminated once per change
    of the still poses (:meth:`.still.StillStats.reduced`, a Schur complement): what
    is left is the revolutions' block on (b_x, c_x, b_y, c_y) plus the sphere's pull
    on (b_x, b_y). The same b, c and normal-matrix variances as the 6×6 (to rounding);
    it runs once per revolution.
    """
    own = solve(st, b0, lam_b, iterations, sandwich=False)
    if own is None:
        return None
    s2 = own.s2
    count = st.count if st.count > 0 else st.n
    s_pp, q_p = still.reduced(1.0 / bz_prior_g ** 2)
    n, sz, szz = st.n / s2, st.s_z / s2, st.s_zz / s2
    gy, gzy = st.s_y / s2, st.s_zy / s2
    # order (b_x, c_x, b_y, c_y), as in solve_with_still: [[Re h, −Im h], [Im h, Re h]]
    m = ((n + lam_b + s_pp[0][0], sz.real, s_pp[0][1], -sz.imag),
         (sz.real, szz, sz.imag, 0.0),
         (s_pp[1][0], sz.imag, n + lam_b + s_pp[1][1], sz.real),
         (-sz.imag, 0.0, sz.real, szz))
    rhs = (gy.real + lam_b * b0.real + q_p[0], gzy.real,
           gy.imag + lam_b * b0.imag + q_p[1], gzy.imag)
    try:
        cov = np.linalg.inv(np.array(m))
    except np.linalg.LinAlgError:
        return None
    bx, cx, by, cy = (cov @ np.array(rhs)).tolist()
    b, c = complex(bx, by), complex(cx, cy)
    cv = cov.tolist()
    vb_model = 0.5 * (cv[0][0] + cv[2][2])
    ac = abs(c)
    _, s2_t = _pseudo_var(st, own.b, own.c, s2, count)
    if ac > 0:
        g1, g3 = c.imag / ac, -c.real / ac
        vc = g1 * g1 * cv[1][1] + 2.0 * g1 * g3 * cv[1][3] + g3 * g3 * cv[3][3]
    else:
        vc = 0.0
    vc_model = vc * (s2_t / s2)
    return Fit(b, c, s2, vb_model, vc_model, count, s2_t, vb_model, vc_model)


#: fewest revolutions for :func:`hac_factor` to say anything (else 1)
HAC_MIN_REVS = 100


def hac_factor(idx: np.ndarray, z: np.ndarray, y: np.ndarray, w: np.ndarray, fit: Fit,
               lags: int | None = None) -> float:
    """How much the revolutions' correlation adds to the variance of ψ (Newey–West).

    ψ's error is ``Σ_k g_k``, ``g_k = γ·u_k`` the share of revolution k (its score
    ``u_k`` from its residual, :attr:`Fit.gamma`). The sandwich takes the revolutions
    as independent, ``Var ≈ Σ g_k²``; with noise that carries over from one revolution
    to the next (a slow sway of the rider, a washboard road, a drifting bias) the
    cross terms add ``2·Σ_L κ_L·Σ_k g_k·g_{k−L}``, Bartlett weights
    ``κ_L = 1 − L/(lags + 1)`` (which keep the sum a variance). Returns that ratio,
    at least 1: a negative estimate is not taken to shrink σ.

    Parameters
    ----------
    idx : ndarray of int, shape (n,)
        Order of the revolutions (consecutive integers for consecutive revolutions).
    z, y : ndarray of complex, shape (n,)
        Regressor and mean specific force of each revolution (G).
    w : ndarray, shape (n,)
        Their weights.
    fit : Fit
        A full fit (with ``gamma``) of these data.
    lags : int, optional
        Default ``floor(4·(n/100)^(2/9))`` (Newey–West's rule; 6 for 1000 revolutions).
    """
    n = idx.size
    if fit.gamma is None or n < HAC_MIN_REVS:
        return 1.0
    order = np.argsort(idx)
    idx, z, y, w = idx[order], z[order], y[order], w[order]
    e = w * (y - fit.b - fit.c * z)
    ez = np.conj(z) * e
    g1, g2, g3, g4 = fit.gamma
    g = g1 * e.real + g2 * ez.real + g3 * e.imag + g4 * ez.imag
    v0 = float(np.dot(g, g))
    if v0 <= 0:
        return 1.0
    lmax = int(4 * (n / 100.0) ** (2.0 / 9.0)) if lags is None else int(lags)
    cross = 0.0
    for lag in range(1, lmax + 1):
        pair = (idx[lag:] - idx[:-lag]) == lag  # both revolutions there, ``lag`` apart
        cross += (1.0 - lag / (lmax + 1.0)) * float(np.dot(g[lag:][pair], g[:-lag][pair]))
    return max(1.0, 1.0 + 2.0 * cross / v0)
