"""Robustness sweeps: the same controller over load masses and external forces.

The load-mass sweep varies the INFLATED mass on the stroke coordinate (what the cylinder
feels), M = m_piston + (I_link + m_D l_CD^2) k3^2, from 0.5x to 2x its nominal value.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from tlw.design.base import Controller, DesignError
from tlw.design.metrics import sensitivity_table
from tlw.design.runner import Scenario, run_closed_loop
from tlw.plant.kinematics import stroke_ratios
from tlw.plant.params import PlantParams

__all__ = ["inflated_mass_kg", "load_mass_variants", "sweep_load_mass", "sweep_external_force"]


def inflated_mass_kg(params: PlantParams, stroke_m: float | None = None) -> float:
    """The mass on the stroke coordinate of the plant ``params``, M = m_piston + (I_link + m_D
    l_CD^2) k3^2 [kg], with k3 = 1 / (l_BC sin phi) (:func:`tlw.plant.kinematics.stroke_ratios`)
    at ``stroke_m`` (default mid-stroke)."""
    s = params.geometry.mid_stroke_m if stroke_m is None else float(stroke_m)
    k3 = float(stroke_ratios(params.geometry, s).k3)
    inertia = params.link.inertia_kg_m2 + params.load.payload_kg * params.geometry.l_cd_m ** 2
    return params.cylinder.piston_mass_kg + inertia * k3 * k3


def load_mass_variants(params: PlantParams, factors=np.linspace(0.5, 2.0, 11), *,
                       stroke_m: float | None = None) -> list[tuple[float, PlantParams]]:
    """Parameter sets, from ``params``, whose inflated mass at ``stroke_m`` (default mid-stroke)
    is ``f`` times the nominal one, for each factor ``f`` of ``factors``.

    The inertia about C needed for ``f M`` is ``J = (f M - m_piston) / k3^2``. Where
    ``J >= I_link`` the extra inertia is a payload at D, ``m_D = (J - I_link) / l_CD^2`` (mass
    and weight: the payload also loads the cylinder by gravity); where ``J < I_link`` (``f < 1``
    for the paper's set without payload) no payload can remove mass, so the payload is zero and
    the link inertia is set to ``J`` (mass only, the gravity moment is unchanged). Raises
    :class:`DesignError` if ``f M`` is not above the piston mass.
    """
    m0 = inflated_mass_kg(params, stroke_m)
    s = params.geometry.mid_stroke_m if stroke_m is None else float(stroke_m)
    k3 = float(stroke_ratios(params.geometry, s).k3)
    l_cd = params.geometry.l_cd_m
    piston, link = params.cylinder.piston_mass_kg, params.link.inertia_kg_m2
    out = []
    for f in np.atleast_1d(np.asarray(factors, dtype=float)):
        if not (np.isfinite(f) and f * m0 > piston):
            raise DesignError(f"factors: expected factors with f M > the piston mass {piston} kg "
                              f"(M = {m0:.6g} kg), got {f}")
        j = (f * m0 - piston) / k3 ** 2
        if j >= link:
            variant = params.with_load(payload_kg=(j - link) / l_cd ** 2)
        else:
            variant = params.with_load(payload_kg=0.0).replace("link", inertia_kg_m2=j)
        out.append((float(f), variant))
    return out


def _controller_for(controller, variant: PlantParams) -> Controller:
    if isinstance(controller, Controller):
        return controller
    if callable(controller):
        made = controller(variant)
        if not isinstance(made, Controller):
            raise DesignError(f"controller factory: expected it to return a Controller, got "
                              f"{type(made).__name__}")
        return made
    raise DesignError(f"controller: expected a Controller or a factory params -> Controller, got "
                      f"{type(controller).__name__}")


def _sweep(controller, scenario, variants, value_name, nominal, as_frame, rtol):
    runs = [(v, run_closed_loop(_controller_for(controller, p), p, scenario, rtol=rtol))
            for v, p in variants]
    if not as_frame:
        return runs
    return sensitivity_table([(v, res.step_metrics()) for v, res in runs], nominal=nominal,
                             value_name=value_name)


def sweep_load_mass(controller: Controller | Callable[[PlantParams], Controller],
                    params: PlantParams, scenario: Scenario, *, masses_kg=None, factors=None,
                    as_frame: bool = False, rtol: float = 1e-7):
    """The same (reset) controller over load masses, on the nonlinear plant.

    Parameters
    ----------
    controller : Controller or callable
        A controller (reset before each run) or a factory ``f(variant_params) -> Controller``.
    masses_kg : array_like or None
        Payloads at D [kg] (``params.with_load(payload_kg=m)``); the swept value is the payload.
    factors : array_like or None
        Factors of the nominal inflated mass (:func:`load_mass_variants`); the swept value is
        the factor. Default (neither given): 0.5 to 2 in 11 steps plus the nominal 1.
    as_frame : bool
        Return :func:`~tlw.design.metrics.sensitivity_table` of the step metrics (nominal: the
        factor 1, or the parameters' own payload) instead of the list of (value, result).
    params : PlantParams
        The nominal plant.
    scenario : Scenario
        The run at each mass.
    rtol : float
        Relative tolerance of the plant integrator.
    """
    if masses_kg is not None and factors is not None:
        raise DesignError("sweep_load_mass: expected masses_kg or factors, got both")
    if masses_kg is not None:
        values = [float(m) for m in np.atleast_1d(masses_kg)]
        nominal = params.load.payload_kg
        if as_frame and nominal not in values:
            values = sorted(values + [nominal])
        variants = [(m, params.with_load(payload_kg=m)) for m in values]
        return _sweep(controller, scenario, variants, "payload_kg", nominal, as_frame, rtol)
    f = np.linspace(0.5, 2.0, 11) if factors is None else np.atleast_1d(factors)
    if factors is None or as_frame:
        f = np.union1d(f, [1.0])
    return _sweep(controller, scenario, load_mass_variants(params, f), "mass_factor", 1.0,
                  as_frame, rtol)


def sweep_external_force(controller: Controller | Callable[[PlantParams], Controller],
                         params: PlantParams, scenario: Scenario, *,
                         forces_N=(-2000.0, -1000.0, 0.0, 1000.0, 2000.0), as_frame: bool = False,
                         rtol: float = 1e-7):
    """The same (reset) controller over static external rod forces [N] (positive against
    extension, ``params.with_load(external_force_N=F)``; each run starts from the holding
    state under its force). Returns a list of (force, result), or with ``as_frame`` the
    sensitivity table of the step metrics (nominal: the parameters' own force). ``forces_N``
    are the forces [N], ``scenario`` the run at each, ``rtol`` the plant integrator's relative
    tolerance."""
    values = [float(v) for v in np.atleast_1d(forces_N)]
    nominal = params.load.external_force_N
    if as_frame and nominal not in values:
        values = sorted(values + [nominal])
    variants = [(v, params.with_load(external_force_N=v)) for v in values]
    return _sweep(controller, scenario, variants, "external_force_N", nominal, as_frame, rtol)
