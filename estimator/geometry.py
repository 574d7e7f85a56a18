"""Geometry of crank, gauges and IMU (paper eqs. 2 and 10, spec/estimator.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import EstimatorError


@dataclass(frozen=True)
class Geometry:
    """What must be known besides the data: β, crank length R and IMU offset r."""

    beta_deg: float = 0.0
    crank_length_mm: float = 175.0
    imu_offset_mm: float = 0.0

    def __post_init__(self) -> None:
        if not self.crank_length_mm > 0:
            raise EstimatorError(f"crank length must be positive, got {self.crank_length_mm} mm")
        if not 0 <= self.imu_offset_mm < self.crank_length_mm:
            raise EstimatorError(
                f"IMU offset must be in [0, R), got {self.imu_offset_mm} mm"
            )


def wrap_deg(x: float) -> float:
    """Wrap an angle to (-180, 180] degrees."""
    y = math.fmod(x, 360.0)
    if y <= -180.0:
        y += 360.0
    elif y > 180.0:
        y -= 360.0
    return y


def delta_deg(alpha_deg: float, beta_deg: float, crank_length_mm: float,
              imu_offset_mm: float) -> float:
    """Angle δ between CO and CO' (eq. 2), degrees."""
    ab = math.radians(alpha_deg + beta_deg)
    r, big_r = imu_offset_mm, crank_length_mm
    return math.degrees(math.atan2(r * math.sin(ab), big_r + r * math.cos(ab)))


def rho_m(alpha_deg: float, beta_deg: float, crank_length_mm: float,
          imu_offset_mm: float) -> float:
    """|CO'|, the radius the IMU turns on, metres (spec/estimator.md)."""
    ab = math.radians(alpha_deg + beta_deg)
    r, big_r = imu_offset_mm, crank_length_mm
    return 1e-3 * math.hypot(big_r + r * math.cos(ab), r * math.sin(ab))


def correct_alpha(alpha_est_deg: float, geometry: Geometry, tol_deg: float = 1e-10,
                  max_iter: int = 50) -> tuple[float, float]:
    """α from α_est: the fixed point of ``α = α_est − β + δ(α, β)`` (eqs. 2, 10).

    Returns
    -------
    alpha_deg, delta_deg : float
        α wrapped to (-180, 180] and the δ at the fixed point. The map is a
        contraction (|dδ/dα| ≤ r/(R−r)), so a few steps suffice.
    """
    g = geometry
    alpha = alpha_est_deg - g.beta_deg
    d = 0.0
    for _ in range(max_iter):
        d = delta_deg(alpha, g.beta_deg, g.crank_length_mm, g.imu_offset_mm)
        new = alpha_est_deg - g.beta_deg + d
        if abs(new - alpha) < tol_deg:
            alpha = new
            break
        alpha = new
    return wrap_deg(alpha), d


def alpha_est_from_alpha(alpha_deg: float, geometry: Geometry) -> float:
    """The inverse of :func:`correct_alpha`: ψ = α + β − δ(α, β), degrees."""
    g = geometry
    return wrap_deg(alpha_deg + g.beta_deg
                    - delta_deg(alpha_deg, g.beta_deg, g.crank_length_mm, g.imu_offset_mm))
