"""MPC at 1 kHz with a 20-sample horizon: the controller's per-step time, beside its peers.

Closed loop on the design model's own discrete linear plant (the paper's cylinder linearised
at mid-stroke, 1 ms), 2,000 samples from rest at 2.0 m; from sample 100 the reference
alternates between +20 mm and -20 mm every 250 samples (one 20 mm and seven 40 mm steps),
which drive the QP against the 10 V voltage limit and the 1 V/sample rate limit (dead zone
off: the linear plant has none). Only the controller's ``step`` is timed (perf_counter
around the call), after a warm-up run that loads the compiled code.

- ours: ``MPC(solver="active-set")``, the online path (condensed QP, unconstrained check,
  compiled dual active-set method warm-started from the last sample's working set), with
  its iterations per solve;
- DAQP (``pip install daqp``, a benchmark peer) on the QPs our run solved, called from
  Python, cold and warm-started from our last sample's active set (as
  ``bench_mpc_export.py`` does), beside our solver called from Python the same way;
- ``MPC(solver="osqp-direct")``: the same QP, OSQP called directly (setup once, update q/l/u);
- plain cvxpy, the Parameter-based problem re-solved each step: with OSQP (warm start, the
  tolerances 1e-9 that make it agree to 1e-6 V) and with Clarabel (the cvxpy path's default);
- python-control's ``control.optimal.create_mpc_iosystem`` (SLSQP on the input sequence) on
  the same cost and hard limits, evaluated at the states of our run over 10 samples at the
  end of the first rate-limited ramp (5 constrained, 5 not; its output and its update both
  solve the problem, both are timed; the ratio is to our median over constrained samples).

``python benchmarks/bench_mpc.py`` prints the JSON record.
"""

from __future__ import annotations

import json
import time

import control
import numpy as np
from scipy.optimize import LinearConstraint

from tlw.design.mpc import MPC
from tlw.design.plant_model import design_model_from_plant
from tlw.plant import load_params

N_STEPS, STEP_AT, PERIOD, STEP_M, RATE_V = 2000, 100, 250, 0.02, 1.0
PYCONTROL_FROM, PYCONTROL_STEPS = STEP_AT + 15, 10   # the end of the rate-limited ramp


def _closed_loop(ctrl: MPC, dm, n: int, record: bool = False):
    a, b, c = (np.asarray(m, float) for m in (dm.sys_d.A, dm.sys_d.B, dm.sys_d.C))
    y0 = dm.operating_stroke_m
    x = np.zeros(a.shape[0])
    times, inputs, states = np.empty(n), np.empty(n), []
    ctrl.qps_ = []              # with record: the solved QPs as bench_mpc_export records them
    for k in range(n):
        y = np.array([y0 + c[0] @ x, 0.0, 0.0])
        r = y0 + _reference(k)
        t0 = time.perf_counter()
        u = ctrl.step(r, y)
        times[k] = time.perf_counter() - t0
        inputs[k] = u
        if record:
            states.append(dict(ctrl.estimate_, u_prev=inputs[k - 1] if k else 0.0))
            if ctrl.status_log_[-1] == "solved":
                ctrl.qps_.append((ctrl._q_qp.copy(), ctrl._l.copy(), ctrl._u.copy(),
                                  ctrl._x_out.copy(), ctrl.active_set_, k,
                                  int(ctrl._qp_state[1])))
        x = a @ x + b[:, 0] * u
    return times, inputs, states


def _reference(k: int) -> float:
    """0, then +-20 mm alternating every 250 samples from sample 100 [m from 2.0 m]."""
    return 0.0 if k < STEP_AT else (STEP_M if ((k - STEP_AT) // PERIOD) % 2 == 0 else -STEP_M)


def _stats(times: np.ndarray) -> dict:
    return {"median": float(np.median(times)), "p99": float(np.percentile(times, 99)),
            "max": float(times.max())}


def _controller(dm, solver: str, **kw) -> MPC:
    # Without the move profile: the step then drives the voltage and rate limits, so that the
    # QP, not only the unconstrained law, is what is timed.
    return MPC(dm, solver=solver, rate_limit_V_per_sample=RATE_V, dead_zone=False,
               operating_stroke_m=dm.operating_stroke_m, move_limits=None, **kw)


def _pycontrol_peer(dm, ours: MPC, states: list[dict]) -> dict:
    """The same cost and hard limits through create_mpc_iosystem, on our run's states."""
    mdl, t = ours.model_, ours._t
    n, n_h = mdl.a.shape[0], ours.horizon
    sys = control.ss(mdl.az, mdl.bz[:, None], np.eye(n + 1), np.zeros((n + 1, 1)), dt=dm.sample_time_s)
    w = np.block([[mdl.qz, mdl.sz[:, None]], [mdl.sz[None, :], np.array([[mdl.rz]])]])
    target = {"z": np.zeros(n + 1), "u": 0.0}

    def stage(z, u):
        e = np.r_[z - target["z"], u - target["u"]]
        return float(e @ w @ e)

    def terminal(z, u):
        e = z - target["z"]
        return float(e @ mdl.pz @ e)

    lim = ours.input_limit_V
    rate = (LinearConstraint, np.r_[np.zeros(n), -1.0, 1.0][None, :], [-RATE_V], [RATE_V])
    mpc = control.optimal.create_mpc_iosystem(
        sys, np.arange(n_h + 1) * dm.sample_time_s, stage,
        [control.optimal.input_range_constraint(sys, [-lim], [lim]), rate], terminal_cost=terminal)
    xc = np.zeros(mpc.nstates)
    t_out, t_upd, diff = [], [], []
    for k in range(PYCONTROL_FROM, PYCONTROL_FROM + PYCONTROL_STEPS):
        s = states[k]
        target["z"] = np.r_[s["target_state"] / t, s["target_input_V"]]
        target["u"] = s["target_input_V"]
        z0 = np.r_[s["state"] / t, s["u_prev"]]
        t0 = time.perf_counter()
        u = float(np.asarray(mpc.output(0.0, xc, z0)).reshape(-1)[0])
        t_out.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        xc = np.asarray(mpc.dynamics(0.0, xc, z0), float).reshape(-1)
        t_upd.append(time.perf_counter() - t0)
        diff.append(abs(u - s["input_V"]))
    out = _stats(np.array(t_out))
    out.update({"steps": PYCONTROL_STEPS, "iosystem_step_median": float(np.median(np.add(t_out, t_upd))),
                "max_input_difference_V": float(max(diff)),
                "note": "SLSQP, hard limits only (no soft stroke rows: inactive here); one "
                        "solve timed (output); the iosystem's update solves again"})
    return out


def bench_mpc() -> dict:
    """Run the comparison; returns the JSON record for benchmarks/run.py."""
    dm = design_model_from_plant(load_params())
    _closed_loop(_controller(dm, "active-set"), dm, 300)             # warm-up: compiled code
    ours = _controller(dm, "active-set")
    t_ours, u_ours, states = _closed_loop(ours, dm, N_STEPS, record=True)
    constrained = np.array([s != "unconstrained" for s in ours.status_log_])
    peers = {}
    for name, solver, kw in [
            ("osqp-direct (same QP, OSQP 1.x called directly)", "osqp-direct", {}),
            ("cvxpy Parameter problem, OSQP warm start", "cvxpy",
             {"solver_settings": {"solver": "OSQP", "eps_abs": 1e-9, "eps_rel": 1e-9,
                                  "max_iter": 20000, "polishing": True}}),
            ("cvxpy Parameter problem, Clarabel", "cvxpy", {})]:
        ctrl = _controller(dm, solver, **kw)
        t_peer, u_peer, _ = _closed_loop(ctrl, dm, N_STEPS)
        rec = _stats(t_peer)
        rec.update({"steps": N_STEPS,
                    "ratio_median_peer_over_ours": rec["median"] / float(np.median(t_ours)),
                    "max_input_difference_V": float(np.abs(u_peer - u_ours).max()),
                    "fallbacks": ctrl.fallbacks_})
        if solver == "osqp-direct":
            rec["constrained_steps"] = _stats(t_peer[constrained])
        peers[name] = rec
    try:
        pc = _pycontrol_peer(dm, ours, states)
        ours_constrained = float(np.median(t_ours[constrained]))
        pc["ratio_median_peer_over_ours_constrained"] = pc["median"] / ours_constrained
        peers["python-control create_mpc_iosystem"] = pc
    except Exception as exc:  # noqa: BLE001 -- a peer that fails is reported, not fatal
        peers["python-control create_mpc_iosystem"] = {"error": f"{type(exc).__name__}: {exc}"}
    try:
        from bench_mpc_export import _daqp_peer, _full_p, _iteration_stats, _ours_on_qps
        qps = ours.qps_
        daqp = _daqp_peer(_full_p(ours), ours._a_qp, qps)
        ours_qp = _ours_on_qps(ours, qps)
        daqp["ratio_median_wall_over_ours_online_constrained"] = (
            daqp["wall"]["median_us"] * 1e-6 / float(np.median(t_ours[constrained])))
        daqp["our_solver_from_python"] = ours_qp
        peers["daqp (same QPs, from Python)"] = daqp
        iterations = _iteration_stats([qp[6] for qp in qps])
    except ImportError as exc:     # daqp is a benchmark peer, not a dependency
        peers["daqp (same QPs, from Python)"] = {"error": f"{type(exc).__name__}: {exc}"}
        iterations = None
    cvx = peers["cvxpy Parameter problem, OSQP warm start"]
    return {"benchmark": "mpc_horizon20_1kHz", "unit": "s",
            "figure": float(np.median(t_ours)), "p99": float(np.percentile(t_ours, 99)),
            "max": float(t_ours.max()), "solver": "active-set (numba Goldfarb-Idnani, warm-started)",
            "steps": N_STEPS, "constrained_steps": int(constrained.sum()),
            "constrained": _stats(t_ours[constrained]),
            "iterations_per_solve_warm_started": iterations,
            "qp": ours.describe()["qp_size"], "fallbacks": ours.fallbacks_,
            "peers": peers, "peer": "cvxpy Parameter problem, OSQP warm start",
            "peer_figure": cvx["median"], "ratio_peer_over_ours": cvx["ratio_median_peer_over_ours"],
            "target": "median <= 2e-4 s, p99 <= 1e-3 s per step (horizon 20, 1 kHz)"}


if __name__ == "__main__":
    print(json.dumps(bench_mpc(), indent=1, allow_nan=False))
