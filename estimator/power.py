"""Forces in the crank frame, power and energy (paper eqs. 1, 3, 15, 16)."""

from __future__ import annotations

import numpy as np

from pedalcal.protocol.messages import G_MPS2

KGF_N = G_MPS2


def forces_nt(fb1: np.ndarray, fb2: np.ndarray, alpha_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Normal and tangential force from the gauge forces (eq. 3).

    ``[F_N, F_T] = Rot(alpha) · [F_B1, F_B2]``; the result has the unit of the input.

    Parameters
    ----------
    fb1, fb2 : array_like, shape (n,)
        Forces along gauge axes B1, B2 (any force unit).
    alpha_deg : float
        Installation angle, degrees.

    Returns
    -------
    f_n, f_t : ndarray, shape (n,)
    """
    a = np.deg2rad(alpha_deg)
    c, s = np.cos(a), np.sin(a)
    fb1 = np.asarray(fb1, dtype=float)
    fb2 = np.asarray(fb2, dtype=float)
    return c * fb1 - s * fb2, s * fb1 + c * fb2


def power_w(f_t_n: np.ndarray, omega_rad_s: np.ndarray, crank_length_m: float) -> np.ndarray:
    """Both-legs power ``P = 2 · F_T · ω · R`` (eq. 1), watts.

    Parameters
    ----------
    f_t_n : array_like, shape (n,)
        Tangential force, N.
    omega_rad_s : array_like, shape (n,)
        Crank rate, rad/s.
    crank_length_m : float
        R, metres.
    """
    return 2.0 * np.asarray(f_t_n) * np.asarray(omega_rad_s) * crank_length_m


def energy_j(p_w: np.ndarray, t_s: np.ndarray) -> float:
    """Energy over a span (eq. 15): trapezoidal integral of power, joules.

    Parameters
    ----------
    p_w : array_like, shape (n,)
    t_s : array_like, shape (n,)
        Sample times, seconds, increasing.
    """
    p = np.asarray(p_w, dtype=float)
    t = np.asarray(t_s, dtype=float)
    if p.size < 2:
        return 0.0
    return float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(t)))
