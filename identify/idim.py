"""Inverse-dynamics identification of a translating axis: mass, viscous and Coulomb friction.

The model of a drive pushing a load (the hydraulic piston, or the EMPS ball-screw axis):

    F(t) = M a(t) + F_v v(t) + F_c sign(v(t)) + F_0

is linear in (M, F_v, F_c, F_0), so with velocity and acceleration from the measured position
(Savitzky-Golay, :func:`tlw.identify.preprocess.derivative`) it is one least-squares problem
(the IDIM-LS method of Gautier; Janot, Gautier et al. use it as the EMPS reference).
Samples with |v| below ``v_min`` are left out: there sign(v) is decided by noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .experiment import IdentificationError
from .preprocess import derivative

__all__ = ["AxisDynamics", "fit_axis_dynamics"]

NAMES = ("mass_kg", "viscous_friction_N_s_per_m", "coulomb_friction_N", "force_offset_N")


@dataclass(frozen=True)
class AxisDynamics:
    """Estimates, their standard errors and the residual RMS [SI units]."""

    mass_kg: float
    viscous_friction_N_s_per_m: float
    coulomb_friction_N: float
    force_offset_N: float
    std_errors: dict
    residual_rms_N: float
    n_samples: int

    def force(self, velocity, acceleration) -> np.ndarray:
        """The model's force [N] for given velocity [m/s] and acceleration [m/s^2]."""
        return (self.mass_kg * np.asarray(acceleration) + self.viscous_friction_N_s_per_m * np.asarray(velocity)
                + self.coulomb_friction_N * np.sign(velocity) + self.force_offset_N)


def fit_axis_dynamics(position_m, force_N, dt_s: float, *, window_s: float = 0.02,
                      v_min_m_per_s: float = 1e-4, edge_samples: int = 100) -> AxisDynamics:
    """IDIM-LS estimate from a measured position (n,) [m] and drive force (n,) [N]."""
    q = np.asarray(position_m, dtype=float).reshape(-1)
    f = np.asarray(force_N, dtype=float).reshape(-1)
    if q.shape != f.shape or q.size < 2 * edge_samples + 10:
        raise IdentificationError(f"position and force: expected equal lengths > {2 * edge_samples + 10}, "
                                  f"got {q.size} and {f.size}")
    v = derivative(q, dt_s, order=1, window_s=window_s)
    a = derivative(q, dt_s, order=2, window_s=2 * window_s)
    keep = np.zeros(q.size, dtype=bool)
    keep[edge_samples:q.size - edge_samples] = True
    keep &= np.abs(v) > v_min_m_per_s
    x = np.c_[a, v, np.sign(v), np.ones_like(v)][keep]
    theta, *_ = np.linalg.lstsq(x, f[keep], rcond=None)
    resid = f[keep] - x @ theta
    s2 = float(resid @ resid) / (keep.sum() - theta.size)
    std = np.sqrt(np.diag(s2 * np.linalg.inv(x.T @ x)))
    return AxisDynamics(*map(float, theta), dict(zip(NAMES, map(float, std))),
                        float(np.sqrt(np.mean(resid ** 2))), int(keep.sum()))
