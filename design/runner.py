"""The closed-loop runner: a controller, the stand's measurement chain and the plant, per sample.

At each sample ``k`` (``t_k = k dt``, ``dt`` the controller's sample time) the runner

1. measures: stroke and chamber pressures of the true state through the stand's chain
   (Gaussian noise of :class:`~tlw.plant.params.Stand`, then the encoder's 0.5 um quantum and
   the pressure ADC's resolution), one sample at a time;
2. asks the controller: ``u_k = controller.step(r_k, measurement)``, clipped to
   +-``valve.command_max_V`` (and, with ``Scenario.command_dac``, rounded to the DAC step);
3. advances the plant one sample with ``u_k`` held: the nonlinear plant through
   :func:`tlw.plant.integrate.make_stepper`, the linear design model
   ``x+ = A x + B u`` (output plus the operating-point stroke), or a user's FMU
   (:class:`tlw.plant.fmu_plant.FmuPlant`, ``plant="fmu"``: one ``fmi2DoStep`` per sample).

The noise streams are those of :class:`~tlw.plant.measurement.MeasurementChain` (children of
``np.random.SeedSequence(seed)`` keyed by the channel name), so a noise-on run records exactly
what ``chain.measure`` makes of its true trajectory with the same seed, and a run is
reproducible from its seed. The run starts from the plant's holding steady state at the
initial stroke (valve centred, :func:`tlw.plant.operating.steady_state`).

A disturbance is a step of the external rod force [N] (positive against extension): from the
sample at ``force_step_time_s`` on, the slot ``P_F_EXT`` of the packed parameter vector holds
``load.external_force_N + force_step_N``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from tlw.design import fastloop
from tlw.design.base import Controller, DesignError
from tlw.design.closed_loop import (SETTLE_RULE, ClosedLoopResult, Scenario, SettleRule,
                                    first_index, run_setup, stop_reason)
from tlw.design.plant_model import DesignModel
from tlw.design.stepplots import plot_closed_loop
from tlw.plant.fmu_plant import FmuPlant
from tlw.plant.integrate import STATUS_OK, make_stepper
from tlw.plant.layout import P_F_EXT, pack
from tlw.plant.params import PlantParams

__all__ = ["Scenario", "SettleRule", "SETTLE_RULE", "ClosedLoopResult", "run_closed_loop",
           "plot_closed_loop", "PATHS"]

_PLANTS = ("nonlinear", "linear", "fmu")
#: The runner's paths: ``"auto"`` takes the compiled loop where it supports the controller.
PATHS = ("auto", "python", "compiled")


def _linear_setup(design_model: DesignModel | None, dt: float, s0: float):
    if not isinstance(design_model, DesignModel):
        raise DesignError(f"design_model: expected a DesignModel for plant='linear', got "
                          f"{type(design_model).__name__}")
    if not np.isclose(design_model.sample_time_s, dt, rtol=1e-9):
        raise DesignError(f"design_model: expected the controller's sample time {dt} s, got "
                          f"{design_model.sample_time_s} s (use with_sample_time)")
    sys = design_model.sys_d
    a, b, c, d = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    if b.shape[1] != 1 or c.shape[0] != 1:
        raise DesignError(f"design_model: expected a single-input single-output model, got "
                          f"{b.shape[1]} inputs, {c.shape[0]} outputs")
    if np.any(d != 0.0):
        raise DesignError(f"design_model: expected D = 0 (no direct feedthrough, no algebraic "
                          f"loop), got D = {d.ravel().tolist()}")
    # The initial state: C x0 = s0 - operating stroke, nearest to rest (min |A x0 - x0|; at
    # rest exactly for a model with a pure integrator, s0 on the operating point gives x0 = 0).
    delta = s0 - design_model.operating_stroke_m
    cpinv = np.linalg.pinv(c)
    x0 = (cpinv * delta)[:, 0]
    if delta != 0.0:
        null = np.linalg.svd(c)[2][1:].T                 # basis of {x : C x = 0}
        if null.size:
            z = np.linalg.lstsq((a - np.eye(a.shape[0])) @ null, -(a - np.eye(a.shape[0])) @ x0,
                                rcond=None)[0]
            x0 = x0 + null @ z
    return a, b[:, 0], c[0], x0, design_model.operating_stroke_m


def run_closed_loop(controller: Controller, params: PlantParams, scenario: Scenario, *,
                    plant: str = "nonlinear", design_model: DesignModel | None = None,
                    rtol: float = 1e-7, reset: bool = True, path: str = "auto",
                    plant_fmu: FmuPlant | None = None) -> ClosedLoopResult:
    """Run ``controller`` in closed loop on the plant (see the module docstring).

    Parameters
    ----------
    controller : Controller
        Runs at its ``sample_time_s`` [s]; reset first unless ``reset=False``.
    params : PlantParams
        The plant (nonlinear) and the measurement chain, command limit and holding pressures
        (both plants).
    scenario : Scenario
    plant : "nonlinear", "linear" or "fmu"
        The nonlinear plant, or the design model's ``sys_d`` (needs ``design_model`` at the
        controller's sample time; the measured pressures are then the holding steady state's,
        plus noise; no force disturbance), or the FMU ``plant_fmu`` (the default when one is
        given).
    design_model : DesignModel, optional
        The linear plant of ``plant="linear"``.
    rtol : float
        Relative tolerance of the plant integrator.
    reset : bool
        Reset the controller before the run.
    plant_fmu : FmuPlant, optional
        The plant of ``plant="fmu"``, stepped on the Python path: instantiated at ``params``
        (its mapped parameters), started at the initial stroke, the tolerance ``rtol`` where
        the map carries one; states (n, 4): stroke, stroke rate, pressures (the holding
        pressures where the FMU has none; NaN rate where it has none).
    path : "auto", "python" or "compiled"
        ``"compiled"``: the whole loop compiled (:mod:`tlw.design.fastloop`: every controller
        of the catalogue; the self-tuner's redesign steps call back into Python), the same run
        to 1e-9 V;
        ``"python"``: the controller's ``step`` called each sample (any controller);
        ``"auto"`` (default): compiled where it is supported, on the nonlinear plant, unless
        the environment sets ``TLW_CLOSED_LOOP=python`` (what the benchmarks use to measure
        both paths of a whole job in one run).

    Returns
    -------
    ClosedLoopResult
        ``settings["path"]`` says which path ran.
    """
    if not isinstance(controller, Controller):
        raise DesignError(f"controller: expected a tlw.design.base.Controller, got "
                          f"{type(controller).__name__}")
    if plant_fmu is not None and plant == "nonlinear":
        plant = "fmu"
    if plant == "fmu" and not isinstance(plant_fmu, FmuPlant):
        raise DesignError(f"plant_fmu: expected an FmuPlant for plant='fmu', got "
                          f"{type(plant_fmu).__name__}")
    if plant_fmu is not None and plant != "fmu":
        raise DesignError(f"plant_fmu: given with plant={plant!r}; expected plant='fmu'")
    if plant not in _PLANTS:
        raise DesignError(f"plant: expected one of {list(_PLANTS)}, got {plant!r}")
    if not (1e-13 <= rtol <= 1e-2):
        raise DesignError(f"rtol: expected a value in [1e-13, 1e-2], got {rtol}")
    if path not in PATHS:
        raise DesignError(f"path: expected one of {list(PATHS)}, got {path!r}")
    if plant == "fmu" and path != "compiled":
        path = "python"
    if path == "compiled" and plant != "nonlinear":
        raise DesignError(f"path='compiled': expected plant='nonlinear', got {plant!r}")
    if path == "auto" and os.environ.get("TLW_CLOSED_LOOP") == "python":
        path = "python"
    if path == "compiled" or (path == "auto" and plant == "nonlinear"
                              and fastloop.supports(controller)):
        return fastloop.run_closed_loop_compiled(controller, params, scenario, rtol=rtol,
                                                 reset=reset)
    su = run_setup(controller, params, scenario)
    dt, s0, r, n, op = su.dt, su.s0, su.r, su.n, su.op
    n_pos, n_p1, n_p2 = su.noise_position_m, su.noise_pressure_1_Pa, su.noise_pressure_2_Pa
    q_pos, q_p = su.position_quantum_m, su.pressure_quantum_Pa
    u_max, sat_level = su.command_max_V, su.saturation_level_V
    q_dac, k_dac = su.dac_quantum_V, su.dac_counts

    if plant == "nonlinear":
        stepper = make_stepper()
        pv = pack(params)
        pv_after = pv.copy()
        pv_after[P_F_EXT] += scenario.force_step_N
        k_force = first_index(scenario.force_step_time_s, dt) if scenario.force_step_N else n
        y = op.state()
        states = np.empty((n, y.size))
    elif plant == "fmu":
        force_before = params.load.external_force_N
        force_after = force_before + scenario.force_step_N
        k_force = first_index(scenario.force_step_time_s, dt) if scenario.force_step_N else n
        if scenario.force_step_N and not plant_fmu.has_force_input:
            raise DesignError(f"force_step_N: the FMU has no input mapped to external_force_N; "
                              f"expected 0, got {scenario.force_step_N} N")
        plant_fmu.instantiate(params, s0, tolerance=rtol, external_force_N=force_before)
        force = force_before
        p_hold = None if plant_fmu.has_pressures else (op.pressure_1_Pa, op.pressure_2_Pa)
        states = np.empty((n, 4))
    else:
        if scenario.force_step_N != 0.0:
            raise DesignError(f"force_step_N: the linear model has no force input; expected 0 "
                              f"for plant='linear', got {scenario.force_step_N} N")
        a, b, c, x, s_op = _linear_setup(design_model, dt, s0)
        states = np.empty((n, x.size))
        p1_op, p2_op = op.pressure_1_Pa, op.pressure_2_Pa

    measured = np.empty((n, 3))
    stroke = np.empty(n)
    command = np.empty(n)
    saturated = np.zeros(n, dtype=bool)
    if reset:
        controller.reset()
    watch = bool(scenario.until_settled)
    k_step = first_index(scenario.step_time_s, dt)
    step = float(r[-1] - r[max(k_step - 1, 0)])
    rule = SETTLE_RULE
    k_min = max(first_index(scenario.duration_s, dt), k_step + 1)
    check_every = max(int(round(rule.check_every_s / dt)), 1)
    n_hold = max(int(round(rule.hold_s / dt)), 4)
    s_range = (params.geometry.stroke_min_m, params.geometry.stroke_max_m)
    stopped = failure = None
    k = 0
    clock = time.perf_counter
    t_ctl = 0.0
    t_start = clock()
    for k in range(n):
        if plant == "nonlinear":
            states[k] = y
            s, p1, p2 = y[0], y[2], y[3]
        elif plant == "fmu":
            y = plant_fmu.outputs()
            if p_hold is not None:
                y = (y[0], y[1], *p_hold)
            states[k] = y
            s, p1, p2 = y[0], y[2], y[3]
        else:
            states[k] = x
            s, p1, p2 = float(c @ x) + s_op, p1_op, p2_op
        stroke[k] = s
        m0, m1, m2 = s + n_pos[k], p1 + n_p1[k], p2 + n_p2[k]
        if q_pos:
            m0 = q_pos * round(m0 / q_pos)
        if q_p:
            m1, m2 = q_p * round(m1 / q_p), q_p * round(m2 / q_p)
        meas = np.array((m0, m1, m2))
        measured[k] = meas
        t0 = clock()
        u = controller.step(r[k], meas)
        t_ctl += clock() - t0
        u = min(max(u, -u_max), u_max)
        if q_dac:
            u = q_dac * min(max(round(u / q_dac), -k_dac), k_dac)
        command[k] = u
        saturated[k] = abs(u) >= sat_level
        if k == n - 1:
            break
        if watch and k >= k_min and (k - k_step) % check_every == 0:
            stopped = stop_reason(stroke, k, r[-1], step, rule, s_range, n_hold)
            if stopped:
                break
        if plant == "nonlinear":
            if k == k_force:
                pv = pv_after
            y, status = stepper(y, u, dt, pv, rtol)
            if status != STATUS_OK or not np.all(np.isfinite(y)):
                failure = (f"plant integration failed at sample {k} (t = {k * dt:.6g} s): "
                           f"step size underflow at rtol {rtol}")
                break
        elif plant == "fmu":
            if k == k_force:
                force = force_after
            failure = plant_fmu.step(u, dt, force)
            if failure:
                break
        else:
            x = a @ x + b * u
    elapsed = clock() - t_start
    if plant == "fmu":
        plant_fmu.terminate()
        if failure:                 # the last state read is the one before the failed step
            failure = f"plant integration failed at sample {k} (t = {k * dt:.6g} s): {failure}"
    settings = {**scenario.settings(), "initial_stroke_m": s0, "plant": plant,
                "sample_time_s": dt, "rtol": rtol,
                "command_limit_V": min(u_max, controller.command_limit_V),
                "controller": controller.describe(), "elapsed_s": elapsed, "controller_s": t_ctl,
                "stroke_range_m": s_range, "stopped": stopped, "plant_failure": failure,
                "path": "python"}
    if plant == "fmu":
        settings["fmu"] = plant_fmu.describe()
    if k + 1 < n:                      # stopped early: keep what was run
        keep = k + 1
        r, stroke, measured, command = r[:keep], stroke[:keep], measured[:keep], command[:keep]
        states, saturated = states[:keep], saturated[:keep]
        n = keep
    return ClosedLoopResult(np.arange(n) * dt, r, stroke, measured, command, states, saturated,
                            settings)
