"""Kinematics of the planar two-link manipulator, the paper Section 2 (eqs 1-22).

Frame ``Axy`` with the origin at the cylinder's base joint A. Link AC is fixed at the angle
``tau`` (eqs 2-3); the cylinder AB of length ``S = S_AB`` points along ``alpha1``; link CD
rotates about C and carries the rod joint B and the end point D. ``alpha3`` is the direction of
the vector B->C (eq 10), so ``B = C - l_BC e3`` and ``D = C - l_CD e3`` with
``e3 = (cos alpha3, sin alpha3)`` (eq 17): B lies between C and D when ``l_CD > l_BC``.
``beta`` is the angle of triangle ABC at A and ``phi`` the angle at B (the transmission angle
between cylinder and link). B lies on the clockwise side of AC (``alpha1 = tau - beta``).

Angles are not wrapped: ``alpha1 = tau - beta`` and ``alpha3 = pi - phi + alpha1`` are
continuous in S, so time series of them can be differentiated directly.

Errata of the printed equations
-------------------------------
Every closed form below was derived again from eqs 10-12 (eqs 11 and 12 solved as 2x2 linear
systems in ``(omega1, omega3)`` and ``(epsilon1, epsilon3)``; determinant
``S l_BC sin(alpha3 - alpha1) = S l_BC sin phi``) and checked numerically in
``tests/test_kinematics.py``.

* Auxiliary ``a`` under eq 16: printed ``a = S'' cos a1 - 2 S' w1 sin a1 - S w1^2 cos a1
  - l_BC w3^2 sin a3``. The first row of eq 12 (which is itself right) gives
  ``l_BC w3^2 cos a3``; the correct form, used here, is
  ``a = S'' cos a1 - 2 S' w1 sin a1 - S w1^2 cos a1 - l_BC w3^2 cos a3``.
  The printed ``b`` is right: ``b = S'' sin a1 + 2 S' w1 cos a1 - S w1^2 sin a1
  - l_BC w3^2 sin a3``. With the printed ``a``, eqs 15-16 give wrong accelerations whenever
  ``omega3 != 0`` (the test suite shows the misfit).
* Eqs 13, 14, 15 and 16 are right as printed, signs included, given the corrected ``a``:
  ``omega1 = -S' cos(a3 - a1) / (S sin(a3 - a1)) = S' cot(phi) / S``,
  ``omega3 = S' / (l_BC sin(a3 - a1)) = S' / (l_BC sin phi)``,
  ``epsilon1 = (a cos a3 + b sin a3) / (S sin(a1 - a3))``,
  ``epsilon3 = (a cos a1 + b sin a1) / (l_BC sin(a3 - a1))``.
* Eq 20 prints ``v_D = l_CD omega3``; the root of eq 20 is the speed ``l_CD |omega3|``, and
  :attr:`KinematicState.v_D` is that non-negative magnitude. The signed rate is ``omega3``.
* Eqs 17, 19 and 21 are right as printed (``x_D = x_C - l_CD cos a3``,
  ``y_D = y_C - l_CD sin a3`` and their time derivatives).

Example
-------
Mid-stroke of the paper's geometry, where the transmission angle is 90 deg:

>>> import math
>>> from tlw.plant.params import load_params
>>> g = load_params().geometry
>>> s = solve_kinematics(g, math.sqrt(7.0), stroke_rate_m_per_s=0.2895)
>>> round(math.degrees(float(s.phi)), 6), round(float(s.omega3), 6)
(90.0, 0.0965)
>>> r = stroke_ratios(g, math.sqrt(7.0))
>>> round(float(r.k3), 6), round(float(r.k1), 12)
(0.333333, 0.0)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .errors import ParameterError
from .kinematic_equations import mechanism_motion, stroke_limits, triangle_angles
from .params import Geometry
from .validate import finite_array

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["KinematicState", "StrokeRatios", "solve_kinematics", "stroke_ratios",
           "stroke_limits"]


def _readonly(value, shape: tuple[int, ...]) -> np.ndarray:
    """A private, read-only float copy of ``value`` with the given shape."""
    arr = np.array(np.broadcast_to(np.asarray(value, dtype=float), shape), dtype=float)
    arr.flags.writeable = False
    return arr


class _ArrayRecord:
    """Base of the frozen result records: read-only arrays of one shape, plain-data exports."""

    def __post_init__(self) -> None:
        names = [f.name for f in dataclasses.fields(self)]
        shape = np.broadcast_shapes(*(np.shape(getattr(self, n)) for n in names))
        for n in names:
            object.__setattr__(self, n, _readonly(getattr(self, n), shape))

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of every field (the broadcast shape of the stroke inputs)."""
        return getattr(self, dataclasses.fields(self)[0].name).shape

    def to_dict(self) -> dict[str, float | list]:
        """Plain data for JSON: a float per field for scalar input, else nested lists."""
        return {f.name: getattr(self, f.name).tolist() for f in dataclasses.fields(self)}

    def to_pandas(self) -> "pd.DataFrame":
        """One row per sample (a single row for scalar input), one column per field.

        Raises :class:`ValueError` for input of more than one dimension.
        """
        if len(self.shape) > 1:
            raise ValueError(
                f"to_pandas: expected scalar or 1-D stroke input, got shape {self.shape}")
        import pandas as pd      # imported here: the command line's kinematics needs no pandas
        return pd.DataFrame({f.name: np.atleast_1d(getattr(self, f.name))
                             for f in dataclasses.fields(self)})


@dataclass(frozen=True, eq=False)
class KinematicState(_ArrayRecord):
    """Positions, velocities and accelerations of the mechanism for given S, S', S''.

    Every field is a read-only float array of the broadcast shape of the inputs (0-d for
    scalar input). Build it with :func:`solve_kinematics`.

    Attributes
    ----------
    x_B, y_B, vx_B, vy_B, ax_B, ay_B : ndarray
        Rod joint B: position [m] (eq 10), velocity [m/s] (eq 11), acceleration [m/s^2]
        (eq 12).
    x_C, y_C : ndarray
        Joint C, eqs 2-3 [m] (constant).
    x_D, y_D, vx_D, vy_D, ax_D, ay_D : ndarray
        End point D: position [m] (eq 17), velocity [m/s] (eq 19), acceleration [m/s^2]
        (eq 21).
    alpha1, alpha3 : ndarray
        Direction of A->B (eq 6) and of B->C (eq 7) [rad], unwrapped.
    beta, phi : ndarray
        Angles of triangle ABC at A (eq 8) and at B (eq 9) [rad], in (0, pi).
    omega1, omega3 : ndarray
        Angular velocities of the cylinder AB and of the link CD, eqs 13-14 [rad/s].
    epsilon1, epsilon3 : ndarray
        Angular accelerations, eqs 15-16 with the corrected ``a`` [rad/s^2].
    r_D : ndarray
        Distance of D from A, eq 18 [m].
    v_D : ndarray
        Speed of D, eq 20 as a magnitude ``l_CD |omega3|`` [m/s], >= 0.
    a_D : ndarray
        Magnitude of the acceleration of D, eq 22 [m/s^2].
    """

    x_B: np.ndarray
    y_B: np.ndarray
    vx_B: np.ndarray
    vy_B: np.ndarray
    ax_B: np.ndarray
    ay_B: np.ndarray
    x_C: np.ndarray
    y_C: np.ndarray
    x_D: np.ndarray
    y_D: np.ndarray
    vx_D: np.ndarray
    vy_D: np.ndarray
    ax_D: np.ndarray
    ay_D: np.ndarray
    alpha1: np.ndarray
    alpha3: np.ndarray
    beta: np.ndarray
    phi: np.ndarray
    omega1: np.ndarray
    omega3: np.ndarray
    epsilon1: np.ndarray
    epsilon3: np.ndarray
    r_D: np.ndarray
    v_D: np.ndarray
    a_D: np.ndarray


@dataclass(frozen=True, eq=False)
class StrokeRatios(_ArrayRecord):
    """Kinematic ratios of the angles to the stroke; read-only arrays like the input's shape.

    ``omega = k S'`` and ``epsilon = k S'' + (dk/dS) S'^2`` for both angles. The power balance
    of an ideal joint gives the moment on link CD about C as ``M = F / k3`` for a cylinder
    force F along AB.

    Attributes
    ----------
    k1 : ndarray
        ``d alpha1 / dS = cot(phi) / S`` [rad/m] (from eq 13).
    k3 : ndarray
        ``d alpha3 / dS = 1 / (l_BC sin phi)`` [rad/m] (from eq 14), always > 0.
    dk1_dS : ndarray
        ``d k1 / dS = -(k1 + (k1 - k3) / sin(phi)^2) / S`` [rad/m^2].
    dk3_dS : ndarray
        ``d k3 / dS = k3 cot(phi) (k3 - k1)`` [rad/m^2].
    """

    k1: np.ndarray
    k3: np.ndarray
    dk1_dS: np.ndarray
    dk3_dS: np.ndarray


def _checked_stroke(geometry: Geometry, stroke_m) -> np.ndarray:
    lo, hi = stroke_limits(geometry)
    s = finite_array("stroke_m", stroke_m)
    bad = ~((s > lo) & (s < hi))
    if bad.any():
        where = "" if s.ndim == 0 else f" at index {np.argwhere(bad)[0].tolist()}"
        raise ParameterError(
            f"stroke_m: expected S_AB in the open interval ({lo:g}, {hi:g}) m "
            f"(|l_AC - l_BC| < S_AB < l_AC + l_BC), got {float(s[bad][0]):g} m{where}")
    return s


def stroke_ratios(geometry: Geometry, stroke_m) -> StrokeRatios:
    """Kinematic ratios ``k1 = d alpha1/dS``, ``k3 = d alpha3/dS`` and their S-derivatives.

    Parameters
    ----------
    geometry : Geometry
        Link lengths [m] and the angle tau [rad].
    stroke_m : float or array_like
        Cylinder length S_AB [m], in ``(|l_AC - l_BC|, l_AC + l_BC)``.

    Returns
    -------
    StrokeRatios
        ``k1``, ``k3`` [rad/m] and ``dk1_dS``, ``dk3_dS`` [rad/m^2], shaped like ``stroke_m``.

    Raises
    ------
    ParameterError
        For a non-finite stroke or one outside the open interval.

    Examples
    --------
    >>> from tlw.plant.params import load_params
    >>> r = stroke_ratios(load_params().geometry, [2.2, 3.0])
    >>> r.k3.round(4).tolist()
    [0.3379, 0.3354]
    """
    s = _checked_stroke(geometry, stroke_m)
    _, phi, _, _ = triangle_angles(geometry, s, np)
    sin_phi, cot_phi = np.sin(phi), np.cos(phi) / np.sin(phi)
    k1 = cot_phi / s                                  # eq 13 with S' = 1
    k3 = 1.0 / (geometry.l_bc_m * sin_phi)            # eq 14 with S' = 1
    # eq 7: phi = pi + alpha1 - alpha3, so d phi / dS = k1 - k3.
    dphi = k1 - k3
    dk1 = -(k1 + dphi / sin_phi**2) / s
    dk3 = -k3 * cot_phi * dphi
    return StrokeRatios(k1=k1, k3=k3, dk1_dS=dk1, dk3_dS=dk3)


def solve_kinematics(geometry: Geometry, stroke_m, stroke_rate_m_per_s=0.0,
                     stroke_accel_m_per_s2=0.0) -> KinematicState:
    """Positions, velocities and accelerations of B and D for a cylinder motion S(t).

    The three inputs broadcast against each other (a trajectory S(t), S'(t), S''(t) as 1-D
    arrays of ``n_samples``, or scalars).

    Parameters
    ----------
    geometry : Geometry
        Link lengths [m] and the angle tau [rad] of link AC; any tau.
    stroke_m : float or array_like
        Cylinder length S_AB [m], in ``(|l_AC - l_BC|, l_AC + l_BC)``.
    stroke_rate_m_per_s : float or array_like, optional
        Piston velocity dS/dt [m/s] (eq 4). Default 0.
    stroke_accel_m_per_s2 : float or array_like, optional
        Piston acceleration d^2S/dt^2 [m/s^2] (eq 5). Default 0.

    Returns
    -------
    KinematicState
        Read-only arrays of the broadcast shape; see its attributes for units.

    Raises
    ------
    ParameterError
        For a non-finite input, a stroke outside the open interval, or inputs that do not
        broadcast.

    Examples
    --------
    >>> from tlw.plant.params import load_params
    >>> s = solve_kinematics(load_params().geometry, [2.2, 3.0], 0.2895)
    >>> s.r_D.round(4).tolist(), s.v_D.round(4).tolist()
    ([2.7203, 3.7859], [0.4891, 0.4855])
    """
    s = _checked_stroke(geometry, stroke_m)
    sd = finite_array("stroke_rate_m_per_s", stroke_rate_m_per_s)
    sdd = finite_array("stroke_accel_m_per_s2", stroke_accel_m_per_s2)
    try:
        s, sd, sdd = np.broadcast_arrays(s, sd, sdd)
    except ValueError:
        raise ParameterError(
            f"stroke inputs: shapes {np.shape(s)}, {np.shape(sd)}, {np.shape(sdd)} "
            f"do not broadcast") from None
    return KinematicState(**mechanism_motion(geometry, s, sd, sdd, np))
