"""Compiled adaptive integration of the plant over a sampled, zero-order-held command.

Embedded explicit Runge-Kutta pairs with first-same-as-last stage reuse and the standard
step-size controller (Hairer, Norsett & Wanner, Solving ODEs I, 2nd ed., 1993, sec. II.4),
compiled with numba:

- ``"bs23"``: Bogacki & Shampine 3(2) (Appl. Math. Lett. 2, 1989; MATLAB's ode23), the
  default: 3 new stages a step, and at the stand's 1 kHz the step is set by the sample
  interval, not by accuracy, so the cheap pair is the fast one.
- ``"dp45"``: Dormand & Prince 5(4) (J. Comp. Appl. Math. 6, 1980; MATLAB's ode45), for tight
  tolerances.

The command is held over each sample interval, and every change of the command is a step
boundary: its discontinuities are never stepped over. ``bs23`` steps across the samples of a
run of equal commands and reads them off each step's cubic Hermite interpolant (third order,
the pair's own); ``dp45`` stops at every sample. Batches of parameter variants run in parallel
threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .compiled import announce_first_build
from .layout import N_STATES
from .model import rhs

__all__ = ["integrate", "integrate_batch", "make_stepper", "kernel_array", "METHODS", "STATUS_OK",
           "STATUS_STEP_TOO_SMALL"]

STATUS_OK = 0
STATUS_STEP_TOO_SMALL = 1

# Typical magnitudes of the states (stroke, rate, p1, p2, spool, spool rate): the absolute
# tolerance of each state is rtol times its scale, so each is controlled in its own unit.
STATE_SCALE = np.array([1.0, 1.0, 1.0e7, 1.0e7, 1.0, 100.0])


def _tableau(a, b, b_low):
    """(A, b, b - b_low, error exponent) as float arrays; the pair is FSAL (last row of A = b)."""
    a = np.array(a, dtype=float)
    b = np.array(b, dtype=float)
    e = b - np.array(b_low, dtype=float)
    return a, b, e


_BS23 = _tableau(
    [[0, 0, 0, 0], [1 / 2, 0, 0, 0], [0, 3 / 4, 0, 0], [2 / 9, 1 / 3, 4 / 9, 0]],
    [2 / 9, 1 / 3, 4 / 9, 0], [7 / 24, 1 / 4, 1 / 3, 1 / 8])
_DP45 = _tableau(
    [[0, 0, 0, 0, 0, 0, 0],
     [1 / 5, 0, 0, 0, 0, 0, 0],
     [3 / 40, 9 / 40, 0, 0, 0, 0, 0],
     [44 / 45, -56 / 15, 32 / 9, 0, 0, 0, 0],
     [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0, 0],
     [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0, 0],
     [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0]],
    [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
    [5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
# name -> (A, b, e, exponent 1/(low order + 1), steps across samples)
METHODS = {"bs23": _BS23 + (1.0 / 3.0, True), "dp45": _DP45 + (1.0 / 5.0, False)}


@njit(cache=True)
def _integrate_one(y0, u, dt, p, rtol, a, b, e, expo, span, scale, out):
    """Fill out[k] with the state at t = k dt; u[k] is held on [k dt, (k+1) dt).

    With ``span`` a run of equal commands is one integration: steps cross the samples inside
    the run, which are read off the cubic Hermite interpolant of each step (third order, the
    order of bs23). Without it every sample interval is stepped to exactly.
    Returns (status, accepted steps, rejected steps)."""
    n = u.shape[0]
    m = N_STATES
    ns = b.shape[0]
    y = y0.copy()
    k = np.empty((ns, m))
    tmp = np.empty(m)
    out[0, :] = y
    h = dt
    h_min = dt * 1e-9
    accepted = 0
    rejected = 0
    i = 0
    while i < n - 1:
        uk = u[i]
        j = i + 1
        if span:
            while j < n - 1 and u[j] == uk:
                j += 1
        t_end = (j - i) * dt
        next_out = i + 1
        rhs(y, uk, p, k[0])
        t = 0.0
        while t < t_end:
            last = t + h >= t_end - 1e-12 * dt
            hs = t_end - t if last else h
            for st in range(1, ns):
                for c in range(m):
                    acc = y[c]
                    for q in range(st):
                        acc += hs * a[st, q] * k[q, c]
                    tmp[c] = acc
                rhs(tmp, uk, p, k[st])
            # FSAL: the last stage was evaluated at the new solution, now in tmp.
            err = 0.0
            for c in range(m):
                ec = 0.0
                for q in range(ns):
                    ec += e[q] * k[q, c]
                sc = rtol * (scale[c] + max(abs(y[c]), abs(tmp[c])))
                err += (hs * ec / sc) ** 2
            err = np.sqrt(err / m)
            if err <= 1.0:
                accepted += 1
                t_new = t_end if last else t + hs
                # Samples strictly inside the step, from the Hermite interpolant.
                while next_out < j and (next_out - i) * dt < t_new - 1e-12 * dt:
                    th = ((next_out - i) * dt - t) / hs
                    h00 = (1.0 + 2.0 * th) * (1.0 - th) ** 2
                    h10 = th * (1.0 - th) ** 2
                    h01 = th * th * (3.0 - 2.0 * th)
                    h11 = th * th * (th - 1.0)
                    for c in range(m):
                        out[next_out, c] = (h00 * y[c] + h01 * tmp[c]
                                            + hs * (h10 * k[0, c] + h11 * k[ns - 1, c]))
                    next_out += 1
                t = t_new
                for c in range(m):
                    y[c] = tmp[c]
                    k[0, c] = k[ns - 1, c]
                if next_out < j and abs((next_out - i) * dt - t) <= 1e-12 * dt:
                    out[next_out, :] = y
                    next_out += 1
                factor = 5.0 if err == 0.0 else min(5.0, 0.9 * err ** -expo)
                # A step cut short by the run's end does not shrink the next one.
                if not last or factor < 1.0 or hs * factor > h:
                    h = hs * factor
            else:
                rejected += 1
                h = hs * max(0.2, 0.9 * err ** -expo)
                if h < h_min:
                    out[i + 1:, :] = np.nan
                    return STATUS_STEP_TOO_SMALL, accepted, rejected
        out[j, :] = y
        i = j
    return STATUS_OK, accepted, rejected


def kernel_array(a) -> np.ndarray:
    """``a`` as a writable, C-contiguous float array, copied only when it is not one: numba
    compiles a kernel again for every new argument type, and a read-only array (the
    workbench's results are) is one; its compilation costs seconds, the copy microseconds."""
    a = np.asarray(a, dtype=float)
    return a if a.flags.writeable and a.flags.c_contiguous else np.array(a, order="C")


def _method(name: str):
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown integration method {name!r}; expected one of {list(METHODS)}") from None


def integrate(y0, u, dt, p, rtol, method="bs23"):
    """States on the sample grid, shape (n, N_STATES), for the commands u (n,) [V] held over
    each interval dt [s], from y0 (N_STATES,), with parameter vector p (N_PARAMS,), relative
    tolerance rtol and the embedded Runge-Kutta pair ``method`` ("bs23" or "dp45").

    Returns (states, status, accepted steps, rejected steps).
    """
    a, b, e, expo, span = _method(method)
    announce_first_build(_integrate_one, "the plant", 20)
    out = np.empty((len(u), N_STATES))
    status, acc, rej = _integrate_one(kernel_array(y0), kernel_array(u), float(dt),
                                      kernel_array(p), float(rtol), a, b, e, expo, span,
                                      STATE_SCALE, out)
    return out, status, acc, rej


@njit(cache=True, parallel=True)
def _batch(y0s, us, dt, ps, rtol, a, b, e, expo, span, scale):
    nv = ps.shape[0]
    out = np.empty((nv, us.shape[1], N_STATES))
    status = np.zeros(nv, dtype=np.int64)
    for j in prange(nv):
        st, _, _ = _integrate_one(y0s[j], us[j], dt, ps[j], rtol, a, b, e, expo, span, scale, out[j])
        status[j] = st
    return out, status


def integrate_batch(y0s, us, dt, ps, rtol, method="bs23"):
    """A batch of variants in parallel threads: y0s (v, N_STATES), us (v, n), ps (v, N_PARAMS);
    sample interval ``dt`` [s], ``rtol`` and ``method`` as for :func:`integrate`.

    Returns (states (v, n, N_STATES), status (v,)).
    """
    a, b, e, expo, span = _method(method)
    announce_first_build(_batch, "the plant's parallel batch", 25)
    return _batch(kernel_array(y0s), kernel_array(us), float(dt), kernel_array(ps), float(rtol),
                  a, b, e, expo, span, STATE_SCALE)


@njit(cache=True)
def _step_one(y, u, dt, p, rtol, a, b, e, expo, scale, out, cmd):
    cmd[0] = u
    cmd[1] = u
    status, _, _ = _integrate_one(y, cmd, dt, p, rtol, a, b, e, expo, False, scale, out)
    return status


@njit(cache=True)
def step_into(y, u, dt, p, rtol, a, b, e, expo, scale, out, k, tmp):
    """:func:`_step_one` without allocating: ``k`` (stages, N_STATES) and ``tmp`` (N_STATES,)
    are the caller's scratch, and ``out[1]`` is the working state. The same operations in the
    same order as :func:`_integrate_one` on one sample interval without spanning (so the same
    bits). Fills out[0] with y, out[1] with the state one interval later; returns the status."""
    m = N_STATES
    ns = b.shape[0]
    for c in range(m):
        out[0, c] = y[c]
        out[1, c] = y[c]
    yw = out[1]
    h = dt
    h_min = dt * 1e-9
    t_end = 1 * dt
    rhs(yw, u, p, k[0])
    t = 0.0
    while t < t_end:
        last = t + h >= t_end - 1e-12 * dt
        hs = t_end - t if last else h
        for st in range(1, ns):
            for c in range(m):
                acc = yw[c]
                for q in range(st):
                    acc += hs * a[st, q] * k[q, c]
                tmp[c] = acc
            rhs(tmp, u, p, k[st])
        err = 0.0
        for c in range(m):
            ec = 0.0
            for q in range(ns):
                ec += e[q] * k[q, c]
            sc = rtol * (scale[c] + max(abs(yw[c]), abs(tmp[c])))
            err += (hs * ec / sc) ** 2
        err = np.sqrt(err / m)
        if err <= 1.0:
            t = t_end if last else t + hs
            for c in range(m):
                yw[c] = tmp[c]
                k[0, c] = k[ns - 1, c]
            factor = 5.0 if err == 0.0 else min(5.0, 0.9 * err ** -expo)
            if not last or factor < 1.0 or hs * factor > h:
                h = hs * factor
        else:
            h = hs * max(0.2, 0.9 * err ** -expo)
            if h < h_min:
                for c in range(m):
                    yw[c] = np.nan
                return STATUS_STEP_TOO_SMALL
    return STATUS_OK


def make_stepper(method="bs23"):
    """A function ``step(y, u, dt, p, rtol) -> (y_next, status)`` that advances the plant by one
    sample interval with the command held: the closed-loop runner's plant step (about 10 us;
    :func:`step_into`, which allocates nothing but the returned state), with the Runge-Kutta
    pair ``method`` ("bs23" or "dp45")."""
    a, b, e, expo, _ = _method(method)
    announce_first_build(step_into, "the plant's sample step", 20)
    out = np.empty((2, N_STATES))
    k = np.empty((b.shape[0], N_STATES))
    tmp = np.empty(N_STATES)

    def step(y, u, dt, p, rtol):
        status = step_into(kernel_array(y), float(u), float(dt), kernel_array(p), float(rtol),
                           a, b, e, expo, STATE_SCALE, out, k, tmp)
        return out[1].copy(), status
    return step
