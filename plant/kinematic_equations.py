"""Eqs 1-22 of the paper written once, for numpy arrays or for plain floats.

The equations take the namespace ``xp`` of their elementwise functions: ``numpy`` for arrays
(:mod:`tlw.plant.kinematics` wraps the result in read-only records), or :data:`SCALAR_MATH`
for one mechanism state in plain floats. The scalar path imports no numpy, so that
``tlw kinematics`` starts in a fraction of numpy's own import time.

The frame, the angle conventions and the errata of the printed equations are documented in
:mod:`tlw.plant.kinematics`.

>>> import math
>>> from tlw.plant.params import load_params
>>> state = scalar_kinematics(load_params().geometry, math.sqrt(7.0), 0.2895)
>>> round(math.degrees(state["phi"]), 6), round(state["omega3"], 6)
(90.0, 0.0965)
"""

from __future__ import annotations

import math
from types import SimpleNamespace

from .errors import ParameterError
from .params import Geometry

__all__ = ["SCALAR_MATH", "FIELD_UNITS", "stroke_limits", "triangle_angles", "mechanism_motion",
           "scalar_kinematics", "with_units"]

# The elementwise functions the equations use, under numpy's names, for plain floats.
SCALAR_MATH = SimpleNamespace(
    pi=math.pi, cos=math.cos, sin=math.sin, arccos=math.acos, hypot=math.hypot,
    clip=lambda x, lo, hi: min(max(x, lo), hi))


# The unit of every quantity :func:`mechanism_motion` returns, as the suffix its key takes in
# JSON (``x_B`` -> ``x_B_m``, ``omega3`` -> ``omega3_rad_per_s``).
FIELD_UNITS = {
    **{f"{axis}_{point}": "m" for point in "BCD" for axis in "xy"},
    **{f"v{axis}_{point}": "m_per_s" for point in "BD" for axis in "xy"},
    **{f"a{axis}_{point}": "m_per_s2" for point in "BD" for axis in "xy"},
    "alpha1": "rad", "alpha3": "rad", "beta": "rad", "phi": "rad",
    "omega1": "rad_per_s", "omega3": "rad_per_s", "epsilon1": "rad_per_s2",
    "epsilon3": "rad_per_s2", "r_D": "m", "v_D": "m_per_s", "a_D": "m_per_s2"}


def with_units(state: dict) -> dict:
    """``state`` (field name -> value) keyed with the unit of each field: ``x_B_m``, ...

    >>> with_units({"x_B": 1.5, "omega3": 0.1})
    {'x_B_m': 1.5, 'omega3_rad_per_s': 0.1}
    """
    return {f"{name}_{FIELD_UNITS[name]}": value for name, value in state.items()}


_GEOMETRY_FIELDS = ("l_ac_m", "l_bc_m", "l_cd_m", "tau_rad")


def stroke_limits(geometry: Geometry) -> tuple[float, float]:
    """Open interval ``(|l_AC - l_BC|, l_AC + l_BC)`` of strokes that close triangle ABC [m].

    >>> from tlw.plant.params import load_params
    >>> stroke_limits(load_params().geometry)
    (1.0, 7.0)
    """
    # Duck-typed: under ``pytest --doctest-modules`` this package is also imported as
    # ``plant``, so an isinstance check against one of the two Geometry classes would fail.
    missing = [n for n in _GEOMETRY_FIELDS if not hasattr(geometry, n)]
    if missing:
        raise TypeError(f"geometry: expected a tlw.plant.params.Geometry, got "
                        f"{type(geometry).__name__} without {missing}")
    return abs(geometry.l_ac_m - geometry.l_bc_m), geometry.l_ac_m + geometry.l_bc_m


def triangle_angles(geometry, s, xp):
    """Angles beta, phi (eqs 8-9), alpha1, alpha3 (eqs 6-7) [rad] for a checked stroke.

    Parameters
    ----------
    geometry : Geometry
        Link lengths [m] and the angle tau [rad].
    s : float or ndarray
        Cylinder length S_AB [m], already checked to close triangle ABC.
    xp : module or namespace
        ``numpy`` for arrays, :data:`SCALAR_MATH` for floats.
    """
    l_ac, l_bc = geometry.l_ac_m, geometry.l_bc_m
    # eq 8, eq 9 (law of cosines); clip only guards the last ulp, the stroke is checked.
    beta = xp.arccos(xp.clip((s**2 + l_ac**2 - l_bc**2) / (2.0 * l_ac * s), -1.0, 1.0))
    phi = xp.arccos(xp.clip((s**2 + l_bc**2 - l_ac**2) / (2.0 * l_bc * s), -1.0, 1.0))
    alpha1 = geometry.tau_rad - beta          # eq 6
    alpha3 = xp.pi - (phi - alpha1)           # eq 7
    return beta, phi, alpha1, alpha3


def mechanism_motion(geometry, s, sd, sdd, xp) -> dict:
    """Positions, velocities and accelerations of B, C and D and the link angles, by name
    (the names and units of :class:`tlw.plant.kinematics.KinematicState`).

    Parameters
    ----------
    geometry : Geometry
        Link lengths [m] and the angle tau [rad].
    s, sd, sdd : float or ndarray
        The checked stroke [m], its rate [m/s] and its acceleration [m/s^2], of one shape.
    xp : module or namespace
        ``numpy`` for arrays, :data:`SCALAR_MATH` for floats.
    """
    l_ac, l_bc, l_cd = geometry.l_ac_m, geometry.l_bc_m, geometry.l_cd_m
    x_c = l_ac * xp.cos(geometry.tau_rad)     # eq 2
    y_c = l_ac * xp.sin(geometry.tau_rad)     # eq 3

    beta, phi, a1, a3 = triangle_angles(geometry, s, xp)
    c1, s1, c3, s3 = xp.cos(a1), xp.sin(a1), xp.cos(a3), xp.sin(a3)

    # eq 10: B = S e1 = C - l_BC e3.
    x_b, y_b = s * c1, s * s1

    # eq 13, eq 14: eq 11 solved for (omega1, omega3), determinant S l_BC sin(a3 - a1).
    omega1 = sd * (s1 * s3 + c1 * c3) / (s * (s1 * c3 - c1 * s3))
    omega3 = sd / (l_bc * (c1 * s3 - s1 * c3))

    # eq 11, first terms of each row: velocity of B.
    vx_b = sd * c1 - s * omega1 * s1
    vy_b = sd * s1 + s * omega1 * c1

    # Auxiliaries under eq 16 from eq 12; `a` corrected: - l_BC omega3^2 cos(alpha3).
    a = sdd * c1 - 2.0 * sd * omega1 * s1 - s * omega1**2 * c1 - l_bc * omega3**2 * c3
    b = sdd * s1 + 2.0 * sd * omega1 * c1 - s * omega1**2 * s1 - l_bc * omega3**2 * s3
    epsilon1 = (a * c3 + b * s3) / (s * (s1 * c3 - c1 * s3))       # eq 15
    epsilon3 = (a * c1 + b * s1) / (l_bc * (c1 * s3 - s1 * c3))    # eq 16

    # eq 12, the terms in S'', omega1, epsilon1 of each row: acceleration of B.
    ax_b = sdd * c1 - 2.0 * sd * omega1 * s1 - s * omega1**2 * c1 - s * epsilon1 * s1
    ay_b = sdd * s1 + 2.0 * sd * omega1 * c1 - s * omega1**2 * s1 + s * epsilon1 * c1

    # eq 17: D = C - l_CD e3 (cos(pi - a3) = -cos a3, sin(pi - a3) = sin a3).
    x_d = x_c + l_cd * xp.cos(xp.pi - a3)
    y_d = y_c - l_cd * xp.sin(xp.pi - a3)
    vx_d = l_cd * omega3 * s3                                       # eq 19
    vy_d = -l_cd * omega3 * c3
    ax_d = l_cd * (omega3**2 * c3 + epsilon3 * s3)                  # eq 21
    ay_d = -l_cd * (-omega3**2 * s3 + epsilon3 * c3)

    return dict(
        x_B=x_b, y_B=y_b, vx_B=vx_b, vy_B=vy_b, ax_B=ax_b, ay_B=ay_b,
        x_C=x_c, y_C=y_c,
        x_D=x_d, y_D=y_d, vx_D=vx_d, vy_D=vy_d, ax_D=ax_d, ay_D=ay_d,
        alpha1=a1, alpha3=a3, beta=beta, phi=phi,
        omega1=omega1, omega3=omega3, epsilon1=epsilon1, epsilon3=epsilon3,
        r_D=xp.hypot(x_d, y_d),                                     # eq 18
        v_D=xp.hypot(vx_d, vy_d),                                   # eq 20, = l_CD |omega3|
        a_D=xp.hypot(ax_d, ay_d),                                   # eq 22
    )


def scalar_kinematics(geometry, stroke_m: float, stroke_rate_m_per_s: float = 0.0,
                      stroke_accel_m_per_s2: float = 0.0) -> dict[str, float]:
    """One mechanism state in plain floats, keyed as :class:`KinematicState`'s fields.

    Parameters
    ----------
    geometry : Geometry
        Link lengths [m] and the angle tau [rad].
    stroke_m : float
        Cylinder length S_AB [m], in ``(|l_AC - l_BC|, l_AC + l_BC)``.
    stroke_rate_m_per_s, stroke_accel_m_per_s2 : float, optional
        Piston velocity [m/s] and acceleration [m/s^2] (eqs 4-5). Default 0.

    Raises
    ------
    ParameterError
        For a non-finite input or a stroke outside the open interval.
    """
    values = {}
    for name, value in (("stroke_m", stroke_m), ("stroke_rate_m_per_s", stroke_rate_m_per_s),
                        ("stroke_accel_m_per_s2", stroke_accel_m_per_s2)):
        try:
            values[name] = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"{name}: expected a real number, got {value!r}") from None
        if not math.isfinite(values[name]):
            raise ParameterError(f"{name}: expected a finite value, got {value!r}")
    lo, hi = stroke_limits(geometry)
    s = values["stroke_m"]
    if not lo < s < hi:
        raise ParameterError(
            f"stroke_m: expected S_AB in the open interval ({lo:g}, {hi:g}) m "
            f"(|l_AC - l_BC| < S_AB < l_AC + l_BC), got {s:g} m")
    return mechanism_motion(geometry, s, values["stroke_rate_m_per_s"],
                            values["stroke_accel_m_per_s2"], SCALAR_MATH)
