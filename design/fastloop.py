"""The compiled closed loop: the runner's per-sample loop in one numba kernel.

:func:`tlw.design.runner.run_closed_loop` calls ``controller.step`` in Python at every sample
(20-70 us a sample, of which the plant's physics is about 1.5 us). For the controllers whose
law is a fixed recursion on arrays, :func:`run_closed_loop_compiled` runs the same loop --
the same measurement chain (noise streams, encoder and ADC quantisation), the same command
clipping and DAC rounding, the same force step and the same plant step
(:func:`tlw.plant.integrate.step_into`, the allocation-free kernel behind ``make_stepper``)
-- with the controller's law as a compiled kernel parameterised by arrays read from the
controller object (:mod:`tlw.design.fastlaws`). The result equals the Python path's to
rounding (the kernels evaluate the same expressions in the same order; only the summation
order of dot products may differ, about 1e-16 relative).

Supported (:func:`supports`, exact classes only: a user's subclass runs through Python):
:class:`~tlw.design.pid.PID` (and ``PI``: filtered derivative, set-point weights,
back-calculation or clamping anti-windup or none, dead-zone compensation, feed-forward,
bumpless start); :class:`~tlw.design.statefb.StateFeedback` with the Kalman observer
(``method`` "place" or "lqr", ``reference`` "model" or "direct", stroke or all three channels
measured); :class:`~tlw.design.mpc.MPC` with ``solver="active-set"`` (its online path whole:
observer, move profile, target, the unconstrained minimiser when it meets every row, otherwise
the same compiled dual active-set solver on the same QP, and the fallbacks; ``status_log_``,
``fallbacks_`` and ``estimate_`` are rebuilt after the run);
:class:`~tlw.design.deadbeat.DampedDeadBeat` (stroke and pressures, or the stroke alone);
:class:`~tlw.design.sequence.SequenceController` with a StateFeedback (Kalman) fine phase
whose operating point is given or measured (``phase_``, ``phase_log_`` and the fine
controller's state are rebuilt); :class:`~tlw.design.adaptive.GainScheduledController` without
a ``schedule``; :class:`~tlw.design.fuzzy.FuzzyPD` (its run-time law is the bilinear
interpolation of the precomputed surface). :class:`~tlw.design.adaptive.SelfTuningController`
runs its law (RLS update, RST redesign) in Python at each of its update samples (every
``decimation``-th) and its held command in the kernel in between: exactly the Python path's
calls. The controller's state is read before and written back after the run, so the
controller ends where ``controller.step`` would have left it.

Runs with ``Scenario.until_settled`` return to Python at every check of the stopping rule
(every 0.25 s), which is the runner's own :func:`tlw.design.closed_loop.stop_reason`.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from tlw.design.adaptive import GainScheduledController, SelfTuningController
from tlw.design.base import Controller, DesignError
from tlw.design.closed_loop import (SETTLE_RULE, ClosedLoopResult, Scenario, first_index,
                                    run_setup, stop_reason)
from tlw.design.deadbeat import DampedDeadBeat
from tlw.design.fastlaws import (python_clip, db_step, dead_zone_inverse, fz_step, gs_step, pid_step,
                                 seq_step, sf_step, db_arrays, db_write_back, fz_arrays,
                                 fz_write_back, gs_arrays, gs_write_back, pid_arrays,
                                 pid_write_back, seq_arrays, seq_supported, seq_write_back,
                                 sf_arrays, sf_operating_point, sf_write_back)
from tlw.design.fuzzy import FuzzyPD
from tlw.design.mpc import MPC
from tlw.design.mpc_qp import STROKE_UNIT_M, qp_data, solve_dual_active_set
from tlw.design.pid import PID
from tlw.design.sequence import SequenceController
from tlw.design.statefb import StateFeedback
from tlw.plant.compiled import announce_first_build
from tlw.plant.integrate import METHODS, STATE_SCALE, STATUS_OK, step_into
from tlw.plant.layout import N_STATES, P_F_EXT, pack
from tlw.plant.params import PlantParams

__all__ = ["supports", "run_closed_loop_compiled"]

_KIND_PID = 0
_KIND_STATEFB = 1
_KIND_MPC = 2
_KIND_DEADBEAT = 3
_KIND_SEQUENCE = 4
_KIND_GAINSCHED = 5
_KIND_FUZZY = 6
_KIND_DECIMATED = 7    # a law in Python every ``decimation`` samples, its held command between

# Why the kernel returned to Python.
_DONE = 0          # the last sample is measured and commanded
_CHECK = 1         # a sample at which the stopping rule is checked
_FAIL = 2          # the plant step failed (step size underflow or a non-finite state)
_LAW = 3           # a sample whose command the controller computes in Python


# ------------------------------------------------------------------------------ MPC law
# The online path of MPC(solver="active-set"): the unconstrained minimiser when it meets every
# row, otherwise the same compiled dual active-set solver on the same dense QP.
# ip: n, nz, horizon, rows, stroke rows, rate (1/0), stroke (1/0), first stroke row,
#     integral (1/0), disturbance (1/0), shortcut (1/0), max_iter, profile (1/0).
# fp: cd, Ts, input limit, rate limit, stroke limits (2), speed, acceleration, dz width,
#     dz threshold, STROKE_UNIT_M, command limit.
# mats: kfull', a_u', f2, phi_y', p_inv, normals, hn, gram, model A (' : transposed, so that
#       the products run column by column, each row summed in its own order), the solver's
#       workspace (the controller's own: it carries the last solve's factor).
# vecs: c, b, bd, gain, m_r, m_d, k_lq, scale, l, u, q, x_out, plan, z0, du, ax, free, x, and
#       the solver's working set (int64: the warm start of the next solve, see
#       tlw.design.mpc_qp.active_set_workspace).
# cs: x (n), d, x_i, u_prev, y_op, profile set, profile pos, profile speed, has plan,
#     plan age, then the last sample's x (n), s (n + 1), r, v, goal.
_MPC_STATUS = ("unconstrained", "solved", "primal infeasible", "maximum iterations reached")
_MPC_FALLBACK = ("", "shifted plan", "clipped LQ")


@njit(cache=True)
def _mpc_step(fp, ip, cs, mats, vecs, ref, y):
    n, nz, nh = ip[0], ip[1], ip[2]                 # ip[3], ip[4]: rows, stroke rows (qp_data's)
    rate, stroke, k_out, integral, dist, shortcut, max_iter, profile = (
        ip[5], ip[6], ip[7], ip[8], ip[9], ip[10], ip[11], ip[12])
    # fp[10], the stroke's unit in the QP, is mpc_qp.STROKE_UNIT_M, which qp_data uses.
    cd, ts, ilim, rlim, s_lo, s_hi, vmax, amax = (fp[0], fp[1], fp[2], fp[3], fp[4], fp[5],
                                                  fp[6], fp[7])
    kfull_t, a_ut, f2, phi_yt, p_inv, normals, hn, gram, am, qp_work = mats
    (c, b, bd, gain, m_r, m_d, k_lq, scale, lb, ub, q, x_out, plan, z0, du, ax, free,
     xn, qp_state) = vecs
    c_d, c_xi, c_up, c_op = n, n + 1, n + 2, n + 3
    c_pf = n + 4
    c_hp = n + 7
    c_est = n + 9
    y_op = cs[c_op]
    ydev = y - y_op
    # 1. observer correction
    acc = 0.0
    for i in range(n):
        acc += c[i] * cs[i]
    innov = ydev - (acc + cd * cs[c_d])
    for i in range(n):
        cs[i] = cs[i] + gain[i] * innov
    if dist != 0:
        cs[c_d] += gain[n] * innov
    # 2. target: the reference clipped to the stroke limits, through the move profile
    lo = s_lo - y_op
    hi = s_hi - y_op
    goal = python_clip(ref - y_op, lo, hi)
    if profile == 0:
        r, v = goal, 0.0
    else:
        if cs[c_pf] == 0.0:
            cs[c_pf] = 1.0
            cs[c_pf + 1] = ydev
            cs[c_pf + 2] = 0.0
        pos, vel = cs[c_pf + 1], cs[c_pf + 2]
        e = goal - pos
        dv = amax * ts
        v_stop = 0.5 * (math.sqrt(dv * dv + 8.0 * amax * abs(e)) - dv)
        v_want = math.copysign(min(vmax, v_stop), e)
        vel += python_clip(v_want - vel, -dv, dv)
        pos += vel * ts
        if abs(vel) <= dv and ((goal - pos) * e <= 0.0 or abs(goal - pos) <= dv * ts):
            pos, vel = goal, 0.0
        cs[c_pf + 1] = pos
        cs[c_pf + 2] = vel
        r, v = pos, vel
    s = cs[c_est + n:c_est + 2 * n + 1]
    for i in range(n + 1):
        s[i] = m_r[i] * r + m_d[i] * cs[c_d]
    us = s[n]
    for i in range(n):
        z0[i] = cs[i] - s[i]
    z0[n] = cs[c_up] - us
    if integral != 0:
        z0[n + 1] = cs[c_xi]
    # 3. QP: the bounds and, with the shortcut, the unconstrained minimiser if it meets every
    #    row (mpc_qp.qp_data, the online path's own loops), else the dual active set
    limits = np.empty(3)
    limits[0] = ilim
    limits[1] = rlim if rate != 0 else 0.0
    limits[2] = 1.0 if stroke != 0 else 0.0
    status = -1
    if qp_data(z0, us, r, lo, hi, cs[c_up], shortcut != 0, limits, k_out, phi_yt, kfull_t, a_ut,
               f2, lb, ub, q, du, ax, free):
        status = 0
        qp_state[0] = 0              # no active row: the next solve starts cold
        for i in range(nh):
            plan[i] = du[i] + us
    if status < 0:
        code = solve_dual_active_set(p_inv, normals, hn, gram, scale, q, lb, ub, max_iter, x_out,
                                     qp_work, qp_state)
        if code == 0:
            status = 1
            for i in range(nh):
                plan[i] = x_out[i] + us
        else:
            qp_state[0] = 0
            status = 1 + code
    fallback = 0
    if status <= 1:
        cs[c_hp] = 1.0
        cs[c_hp + 1] = 0.0
        u = plan[0]
    else:
        if cs[c_hp] != 0.0 and cs[c_hp + 1] + 1 < nh:
            cs[c_hp + 1] += 1.0
            fallback = 1
            u = plan[int(cs[c_hp + 1])]
        else:
            fallback = 2
            acc = 0.0
            for i in range(nz):
                acc += k_lq[i] * z0[i]
            u = us + acc
            if rate != 0:
                u = python_clip(u, cs[c_up] - rlim, cs[c_up] + rlim)
            u = python_clip(u, -ilim, ilim)
    # 4. observer prediction, integral
    for i in range(n):
        cs[c_est + i] = cs[i]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += am[i, j] * cs[j]
        xn[i] = acc + b[i] * u + bd[i] * cs[c_d]
    for i in range(n):
        cs[i] = xn[i]
    if integral != 0 and abs(u) < ilim * (1.0 - 1e-6):
        cs[c_xi] -= ts * (ydev - r)
    cs[c_up] = u
    cs[c_est + 2 * n + 1] = r
    cs[c_est + 2 * n + 2] = v
    cs[c_est + 2 * n + 3] = goal
    return python_clip(dead_zone_inverse(u, fp[8], fp[9]), -fp[11], fp[11]), status + 10 * fallback


def mpc_arrays(ctl: MPC):
    mdl, qp, dense = ctl.model_, ctl.qp_, ctl._dense
    n, nz, nh = mdl.a.shape[0], mdl.az.shape[0], ctl.horizon
    ml = ctl.move_limits
    ip = np.array([n, nz, nh, ctl._a_u.shape[0], qp.phi_y.shape[0], int(ctl._rate),
                   int(ctl._stroke), ctl._n_out0, int(bool(mdl.integral)),
                   int(ctl.offset_free == "disturbance"), int(ctl.unconstrained_shortcut),
                   int(ctl.solver_settings["max_iter"]), int(ml is not None)], dtype=np.int64)
    fp = np.array([float(mdl.cd), ctl.sample_time_s, ctl.input_limit_V,
                   ctl.rate_limit_V if ctl._rate else 0.0, *ctl.stroke_limits_m,
                   ml.velocity_m_per_s if ml is not None else 0.0,
                   ml.acceleration_m_per_s2 if ml is not None else 0.0,
                   ctl._dzc.width_V, ctl._dzc.threshold_V, STROKE_UNIT_M,
                   ctl.command_limit_V])
    c2 = np.ascontiguousarray
    mats = tuple(c2(m, dtype=float) for m in (ctl._kfull.T, ctl._a_u.T, ctl._f2, qp.phi_y.T,
                                              dense.p_inv, dense.normals, dense.hn, dense.gram,
                                              mdl.a, ctl._qp_work))
    plan = np.zeros(nh) if ctl._plan is None else np.array(ctl._plan, float)
    vecs = tuple(c2(v, dtype=float).copy() for v in (
        mdl.c[0], mdl.b, mdl.bd, ctl._gain, ctl._m_r, ctl._m_d, qp.k_lq, dense.scale, ctl._l,
        ctl._u, ctl._q_qp, ctl._x_out, plan, np.zeros(nz), np.zeros(nh),
        np.zeros(ctl._a_u.shape[0]), np.zeros(qp.phi_y.shape[0]), np.zeros(n))) + (
        ctl._qp_state.copy(),)
    prof = ctl._profile_m
    cs = np.concatenate([ctl._x, [ctl._d, ctl._xi, ctl._u_prev, ctl._y_op,
                                  0.0 if prof is None else 1.0, prof or 0.0, ctl._profile_m_per_s,
                                  0.0 if ctl._plan is None else 1.0, ctl._plan_age],
                         np.zeros(2 * n + 4)])
    return fp, ip, cs, mats, vecs


def _mpc_write_back(ctl: MPC, cs: np.ndarray, vecs, codes: np.ndarray) -> None:
    n = ctl.model_.a.shape[0]
    ctl._x = cs[:n].copy()
    ctl._d, ctl._xi, ctl._u_prev = float(cs[n]), float(cs[n + 1]), float(cs[n + 2])
    ctl._profile_m = float(cs[n + 5]) if cs[n + 4] else None
    ctl._profile_m_per_s = float(cs[n + 6])
    ctl._plan = vecs[12].copy() if cs[n + 7] else None
    ctl._plan_age = int(cs[n + 8])
    ctl._l[:], ctl._u[:], ctl._q_qp[:], ctl._x_out[:] = vecs[8], vecs[9], vecs[10], vecs[11]
    ctl._qp_state[:] = vecs[18]
    log = ctl.status_log_
    for code in codes:
        status, fallback = _MPC_STATUS[code % 10], _MPC_FALLBACK[code // 10]
        if fallback:
            ctl.fallbacks_ += 1
            log.append(f"fallback ({status}): {fallback}")
        else:
            log.append(status)
    if codes.size:
        e = cs[n + 9:]
        ctl.estimate_ = {"input_V": float(cs[n + 2]), "state": ctl._t * e[:n],
                         "disturbance": float(cs[n]), "target_state": ctl._t * e[n:2 * n],
                         "target_input_V": float(e[2 * n]),
                         "reference_m": float(e[2 * n + 1]) + ctl._y_op,
                         "reference_m_per_s": float(e[2 * n + 2]),
                         "goal_m": float(e[2 * n + 3]) + ctl._y_op,
                         "integral_m_s": float(cs[n + 1])}


# ---------------------------------------------------------------------------- the loop
@njit(cache=True)
def _run(kind, fp, ip, cs, wk, mats, vecs, codes, cmd_limit, k, resume, n, r, n_pos, n_p1,
         n_p2, q_pos, q_p, u_max, sat_level, q_dac, k_dac, watch, k_min, k_step, check_every, k_force, pv,
         pv_after, dt, rtol, ta, tb, te, expo, scale, y, states, stroke, measured, command,
         saturated, out, kbuf, tmp):
    """Samples k, k+1, ... of the runner's loop; returns (k, reason) at the last sample, at a
    sample where the stopping rule is due, at a failed plant step, or (the decimated law) at
    a sample whose command Python computes, measured, not commanded. ``resume``: sample k
    is already measured and commanded (continue with its plant step). ``y`` is the state at
    the current sample on entry and is advanced in place."""
    m = y.shape[0]
    while True:
        if not resume:
            for c in range(m):
                states[k, c] = y[c]
            s, p1, p2 = y[0], y[2], y[3]
            stroke[k] = s
            m0, m1, m2 = s + n_pos[k], p1 + n_p1[k], p2 + n_p2[k]
            if q_pos != 0.0:
                m0 = q_pos * np.rint(m0 / q_pos)       # Python's round: half to even
            if q_p != 0.0:
                m1 = q_p * np.rint(m1 / q_p)
                m2 = q_p * np.rint(m2 / q_p)
            measured[k, 0] = m0
            measured[k, 1] = m1
            measured[k, 2] = m2
            if kind == _KIND_PID:
                u = pid_step(fp, ip, cs, r[k], m0)
            elif kind == _KIND_STATEFB:
                u = sf_step(fp, ip, cs, wk, r[k], m0, m1, m2)
            elif kind == _KIND_MPC:
                u, code = _mpc_step(fp, ip, cs, mats, vecs, r[k], m0)
                codes[k] = code
            elif kind == _KIND_DEADBEAT:
                u = db_step(fp, ip, cs, wk, r[k], m0, m1, m2)
            elif kind == _KIND_SEQUENCE:
                u, code = seq_step(fp, ip, cs, wk, r[k], m0, m1, m2)
                codes[k] = code
            elif kind == _KIND_GAINSCHED:
                u = gs_step(fp, cs, r[k], m0)
            elif kind == _KIND_FUZZY:
                u = fz_step(fp, ip, cs, mats[0], r[k], m0)
            else:
                # cs: the controller's sample counter, held command, pending (1/0), command
                if cs[2] != 0.0:                  # computed by controller.step in Python
                    u = cs[3]
                    cs[2] = 0.0
                elif int(cs[0]) % ip[0] != 0:     # between updates: the held command
                    u = cs[1]
                    cs[0] += 1.0
                else:
                    return k, _LAW
            # Controller.step's saturation (idempotent after the laws' own)
            u = python_clip(u, -cmd_limit, cmd_limit)
            u = python_clip(u, -u_max, u_max)
            if q_dac != 0.0:
                u = q_dac * python_clip(np.rint(u / q_dac), -k_dac, k_dac)
            command[k] = u
            saturated[k] = abs(u) >= sat_level
            if k == n - 1:
                return k, _DONE
            if watch and k >= k_min and (k - k_step) % check_every == 0:
                return k, _CHECK
        resume = False
        p = pv_after if k >= k_force else pv
        status = step_into(y, command[k], dt, p, rtol, ta, tb, te, expo, scale, out, kbuf, tmp)
        finite = True
        for c in range(m):
            y[c] = out[1, c]
            if not np.isfinite(y[c]):
                finite = False
        if status != STATUS_OK or not finite:
            return k, _FAIL
        k += 1


# --------------------------------------------------------------------------- interface
# Placeholders of the MPC's arrays for the other laws (one compiled signature for all).
_NO_MATS = tuple(np.zeros((1, 1)) for _ in range(10))
_NO_VECS = tuple(np.zeros(1) for _ in range(18)) + (np.zeros(1, np.int64),)


def _kind(controller) -> int | None:
    """The kernel of ``controller``, or None. Exact classes only (a subclass may change the
    law), with the base class's ``step`` and no per-instance override of the law."""
    if not isinstance(controller, Controller) or type(controller).step is not Controller.step:
        return None
    if any(k in vars(controller) for k in ("step", "_step")):
        return None
    if type(controller) is PID:
        return _KIND_PID
    if type(controller) is StateFeedback and controller.observer == "kalman":
        return _KIND_STATEFB
    if type(controller) is MPC and controller.solver == "active-set":
        return _KIND_MPC
    if type(controller) is DampedDeadBeat:
        return _KIND_DEADBEAT
    if type(controller) is SequenceController and seq_supported(controller):
        return _KIND_SEQUENCE
    if type(controller) is GainScheduledController and controller.schedule is None:
        return _KIND_GAINSCHED
    if type(controller) is FuzzyPD:
        return _KIND_FUZZY
    if type(controller) is SelfTuningController:
        return _KIND_DECIMATED
    return None


def supports(controller) -> bool:
    """True if :func:`run_closed_loop_compiled` has a compiled law for ``controller``."""
    return _kind(controller) is not None


def _measure0(y0, n_pos, n_p1, n_p2, q_pos, q_p) -> np.ndarray:
    """The first sample's measurement, as the runner computes it."""
    m0, m1, m2 = y0[0] + n_pos[0], y0[2] + n_p1[0], y0[3] + n_p2[0]
    if q_pos:
        m0 = q_pos * round(m0 / q_pos)
    if q_p:
        m1, m2 = q_p * round(m1 / q_p), q_p * round(m2 / q_p)
    return np.array((m0, m1, m2))


def run_closed_loop_compiled(controller: Controller, params: PlantParams, scenario: Scenario, *,
                             rtol: float = 1e-7, reset: bool = True) -> ClosedLoopResult:
    """:func:`tlw.design.runner.run_closed_loop` on the nonlinear plant, compiled.

    Parameters
    ----------
    controller : Controller
        One for which :func:`supports` is true (DesignError otherwise); reset first unless
        ``reset=False``; its state is written back after the run.
    params : PlantParams
        The plant, the measurement chain and the command limit.
    scenario : Scenario
    rtol : float
        Relative tolerance of the plant integrator.
    reset : bool
        Reset the controller before the run.

    Returns
    -------
    ClosedLoopResult
        As the runner's, with ``settings["path"] = "compiled"``; ``controller_s`` is the whole
        loop's time [s] (the compiled law is not timed on its own).
    """
    kind = _kind(controller)
    if kind is None:
        what = type(controller).__name__
        if isinstance(controller, StateFeedback):
            what += f" with observer={controller.observer!r}"
        elif isinstance(controller, MPC):
            what += f" with solver={controller.solver!r}"
        elif isinstance(controller, GainScheduledController):
            what += " with a schedule"
        elif isinstance(controller, SequenceController):
            what += f" with a {type(controller.fine).__name__} fine phase"
        raise DesignError(f"controller: expected one with a compiled law (PID, PI, StateFeedback "
                          f"with the Kalman observer, MPC with the active-set solver, "
                          f"DampedDeadBeat, SequenceController with a StateFeedback fine phase, "
                          f"GainScheduledController without a schedule, FuzzyPD, "
                          f"SelfTuningController), got {what}")
    if not isinstance(params, PlantParams):
        raise DesignError(f"params: expected a PlantParams, got {type(params).__name__}")
    if not isinstance(scenario, Scenario):
        raise DesignError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    if not (1e-13 <= rtol <= 1e-2):
        raise DesignError(f"rtol: expected a value in [1e-13, 1e-2], got {rtol}")
    su = run_setup(controller, params, scenario)
    dt, s0, r, n, op = su.dt, su.s0, su.r, su.n, su.op
    n_pos, n_p1, n_p2 = su.noise_position_m, su.noise_pressure_1_Pa, su.noise_pressure_2_Pa
    q_pos, q_p = su.position_quantum_m, su.pressure_quantum_Pa
    u_max, sat_level = su.command_max_V, su.saturation_level_V
    q_dac, k_dac = su.dac_quantum_V, su.dac_counts

    pv = pack(params)
    pv_after = pv.copy()
    pv_after[P_F_EXT] += scenario.force_step_N
    k_force = first_index(scenario.force_step_time_s, dt) if scenario.force_step_N else n
    y = np.array(op.state(), dtype=float)
    if y.size != N_STATES:
        raise DesignError(f"params: expected a plant of {N_STATES} states, got {y.size}")
    ta, tb, te, expo, _ = METHODS["bs23"]          # make_stepper's default method
    states = np.empty((n, y.size))
    measured = np.empty((n, 3))
    stroke = np.empty(n)
    command = np.empty(n)
    saturated = np.zeros(n, dtype=bool)
    out = np.empty((2, N_STATES))
    kbuf = np.empty((tb.shape[0], N_STATES))        # the plant step's stages
    tmp = np.empty(N_STATES)

    if reset:
        controller.reset()
    mats, vecs = _NO_MATS, _NO_VECS
    codes = np.zeros(n, dtype=np.int64)
    wk = np.empty(1)
    cmd_limit = float(controller.command_limit_V)
    if kind == _KIND_PID:
        fp, ip, cs = pid_arrays(controller)
    elif kind == _KIND_STATEFB:
        if controller._op is None:
            controller._op = sf_operating_point(
                controller, _measure0(y, n_pos, n_p1, n_p2, q_pos, q_p))
        fp, ip, cs = sf_arrays(controller)
        wk = np.empty(3 + int(ip[1]) + int(ip[0]))    # the law's scratch
    elif kind == _KIND_DEADBEAT:
        fp, ip, cs, wk = db_arrays(controller)
    elif kind == _KIND_SEQUENCE:
        fp, ip, cs, wk = seq_arrays(controller)
    elif kind == _KIND_GAINSCHED:
        fp, cs = gs_arrays(controller)
        ip = np.zeros(1, dtype=np.int64)
    elif kind == _KIND_FUZZY:
        fp, ip, cs, surface = fz_arrays(controller)
        mats = (surface,) + _NO_MATS[1:]
    elif kind == _KIND_DECIMATED:
        fp = np.zeros(1)
        ip = np.array([controller.decimation], dtype=np.int64)
        cs = np.array([controller._k, controller._held, 0.0, 0.0], dtype=float)
    else:
        if controller._y_op is None:
            controller._y_op = float(_measure0(y, n_pos, n_p1, n_p2, q_pos, q_p)[0])
        fp, ip, cs, mats, vecs = mpc_arrays(controller)

    watch = bool(scenario.until_settled)
    k_step = first_index(scenario.step_time_s, dt)
    step = float(r[-1] - r[max(k_step - 1, 0)])
    rule = SETTLE_RULE
    k_min = max(first_index(scenario.duration_s, dt), k_step + 1)
    check_every = max(int(round(rule.check_every_s / dt)), 1)
    n_hold = max(int(round(rule.hold_s / dt)), 4)
    s_range = (params.geometry.stroke_min_m, params.geometry.stroke_max_m)
    stopped = failure = None
    clock = time.perf_counter
    t_start = clock()
    k, resume = 0, False
    announce_first_build(_run, "the closed loop (every catalogue controller with the plant)", 30)
    while True:
        k, why = _run(kind, fp, ip, cs, wk, mats, vecs, codes, cmd_limit, k, resume, n, r, n_pos,
                      n_p1, n_p2, float(q_pos), float(q_p), u_max, float(sat_level), float(q_dac),
                      float(k_dac), watch, k_min, k_step, check_every, k_force, pv, pv_after,
                      float(dt), float(rtol), ta, tb, te, float(expo), STATE_SCALE, y, states,
                      stroke, measured, command, saturated, out, kbuf, tmp)
        if why == _LAW:
            # The law's update sample: controller.step as the runner calls it, then the
            # kernel measures the sample again (the same values) and applies the command.
            controller._k = int(cs[0])            # the held samples the kernel counted
            u = controller.step(r[k], measured[k].copy())
            cs[0], cs[1], cs[2], cs[3] = controller._k, controller._held, 1.0, u
            resume = False
            continue
        if why == _CHECK:
            stopped = stop_reason(stroke, k, r[-1], step, rule, s_range, n_hold)
            if stopped:
                break
            resume = True
            continue
        if why == _FAIL:
            failure = (f"plant integration failed at sample {k} (t = {k * dt:.6g} s): "
                       f"step size underflow at rtol {rtol}")
        break
    elapsed = clock() - t_start
    if kind == _KIND_PID:
        pid_write_back(controller, cs)
    elif kind == _KIND_STATEFB:
        sf_write_back(controller, cs)
    elif kind == _KIND_DEADBEAT:
        db_write_back(controller, cs)
    elif kind == _KIND_SEQUENCE:
        seq_write_back(controller, cs, codes[:k + 1])
    elif kind == _KIND_GAINSCHED:
        gs_write_back(controller, cs)
    elif kind == _KIND_FUZZY:
        fz_write_back(controller, cs)
    elif kind == _KIND_DECIMATED:
        controller._k = int(cs[0])
    else:
        _mpc_write_back(controller, cs, vecs, codes[:k + 1])
    settings = {**scenario.settings(), "initial_stroke_m": s0, "plant": "nonlinear",
                "sample_time_s": dt, "rtol": rtol,
                "command_limit_V": min(u_max, controller.command_limit_V),
                "controller": controller.describe(), "elapsed_s": elapsed, "controller_s": elapsed,
                "stroke_range_m": s_range, "stopped": stopped, "plant_failure": failure,
                "path": "compiled"}
    if k + 1 < n:                      # stopped early: keep what was run
        keep = k + 1
        r, stroke, measured, command = r[:keep], stroke[:keep], measured[:keep], command[:keep]
        states, saturated = states[:keep], saturated[:keep]
        n = keep
    return ClosedLoopResult(np.arange(n) * dt, r, stroke, measured, command, states, saturated,
                            settings)
