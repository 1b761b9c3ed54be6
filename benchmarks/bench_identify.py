"""ARX and subspace fits on 100,000 samples, side by side with established packages.

Data: the tlw plant linearised at mid-stroke (valve command [V] -> piston velocity [m/s], its
three stable modes), discretised at 1 kHz, driven by a PRBS, with white noise on the output
(20 dB below the output's RMS) for the subspace case, and in equation-error form 1/A(q) e
for ARX (also 20 dB below; least squares is then consistent for every package alike). 100,000 samples to estimate,
20,000 more to validate; the fit % is free-run simulation on the validation part, computed
by the same function for every model.

Peers (installed only for the benchmark; each is skipped with a note if missing):
SIPPY (PyPI sippy-unipi) for ARX and N4SID, nfoursid for N4SID.

Every fit runs as a user gets it: no thread pinning here (the library itself limits BLAS to
one thread inside its fits, :mod:`tlw.identify.threads`). Times are the median of repeated
fits after a warm-up, with min, max and interquartile range beside it. :func:`bench_threads`
times ARX(4, 4, 1) and N4SID of order 3 at the library's default against the same fits with
that limit bypassed (BLAS at the machine's default thread count, as before the limit),
interleaved so that both see the same load from other processes.
"""

from __future__ import annotations

import contextlib
import os
import time

import control
import numpy as np

import tlw.identify.arx as arx_module
from tlw.identify.arx import ARX
from tlw.identify.experiment import Experiment
from tlw.identify.models import LinearModel
from tlw.identify.subspace import Subspace
from tlw.identify.validation import compare
from tlw.plant import load_params
from tlw.plant.linearise import linearise
from tlw.plant.signals import prbs

N_EST, N_VAL, DT = 100_000, 20_000, 1e-3
ORDER = 3
REPEAT = 11          # fits per timing (median and spread)
REPEAT_PEER = 3      # the peers are slower: fewer repetitions


def _data(seed: int = 0):
    lm = linearise(load_params(), 2.0, 1.0, outputs=("stroke_rate_m_per_s",))
    a = lm.ss.A[1:, 1:]          # drop the stroke integrator: velocity and pressures
    b = lm.ss.B[1:]
    c = np.array([[1.0, 0.0, 0.0]])
    sysd = control.c2d(control.ss(a, b, c, 0), DT)
    n = N_EST + N_VAL
    u = prbs(n * DT, 1 / DT, 1.0, band_Hz=40.0, seed=seed).command_V
    y0 = control.forced_response(sysd, U=u).outputs.reshape(-1)
    rng = np.random.default_rng(seed)
    noise = 0.1 * np.std(y0) * rng.standard_normal(n)
    return u, y0, noise, sysd


def _experiments(u, y):
    e = Experiment.from_arrays(u, y, DT, input_names=("command_V",), output_names=("v_m_per_s",))
    return e.window(0, N_EST), e.window(N_EST)


def _fit_of(model: LinearModel, val: Experiment) -> float:
    return float(compare(model, val, mode="simulation").fit_percent[0])


def spread(times_s, cpu_s=None) -> dict:
    """Median, min, max and interquartile range [s] of repeated timings (and the median CPU
    time [s] of the process, if given)."""
    t = np.asarray(times_s, float)
    q1, q3 = np.percentile(t, [25, 75])
    out = {"median": float(np.median(t)), "min": float(t.min()), "max": float(t.max()),
           "iqr": float(q3 - q1), "repeats": int(t.size)}
    if cpu_s is not None:
        out["cpu_median"] = float(np.median(cpu_s))
    return out


def _timed(fn, repeat: int = REPEAT):
    """(spread of the wall times, output of the last call) of ``repeat`` calls."""
    times, cpu, out = [], [], None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return spread(times, cpu), out


def _record(name, ours, ours_fit, peers):
    best = min((p for p in peers if p.get("figure") is not None), key=lambda p: p["figure"], default=None)
    return {"benchmark": name, "unit": "s", "figure": ours["median"], "spread": ours,
            "fit_percent": ours_fit, "peers": peers,
            "peer_figure": None if best is None else best["figure"],
            "ratio_peer_over_ours": None if best is None else best["figure"] / ours["median"],
            "target": "<= 1 s; fit % >= the peers', time <= the peers'"}


def _peer(name, stats, **extra):
    return {"peer": name, "figure": stats["median"], "spread": stats, **extra}


def bench_arx() -> dict:
    u, y0, noise, sysd = _data(1)
    # Equation-error data: filter the noise through 1/A of the true denominator.
    from scipy.signal import lfilter
    den = np.asarray(control.ss2tf(sysd).den[0][0])
    colored = lfilter([1.0], den, noise)
    y = y0 + colored * (0.1 * np.std(y0) / np.std(colored))
    est, val = _experiments(u, y)
    ARX(ORDER, ORDER, 1).fit(est.window(0, 2000))                      # warm-up
    t, fit = _timed(lambda: ARX(ORDER, ORDER, 1).fit(est))
    peers = []
    try:
        import sippy_unipi
        # SIPPY's third order is the delay beyond one sample: 0 is tlw's nk = 1.
        tp, res = _timed(lambda: sippy_unipi.system_identification(
            est.y[:, 0], est.u[:, 0], "ARX", ARX_orders=[ORDER, ORDER, 0], tsample=DT), REPEAT_PEER)
        g = control.tf(np.asarray(res.NUMERATOR, float).ravel(), np.asarray(res.DENOMINATOR, float).ravel(), DT)
        peer = LinearModel("arx", g, DT, ("command_V",), ("v_m_per_s",))
        peers.append(_peer("SIPPY (sippy-unipi) ARX, LLS", tp, fit_percent=_fit_of(peer, val)))
    except Exception as exc:  # noqa: BLE001 - a missing or failing peer is reported, not fatal
        peers.append({"peer": "SIPPY ARX", "figure": None, "note": f"{type(exc).__name__}: {exc}"[:200]})
    return _record("arx_100k_samples", t, _fit_of(fit.model_, val), peers)


def bench_subspace() -> dict:
    u, y0, noise, _ = _data(2)
    est, val = _experiments(u, y0 + noise)
    Subspace(ORDER).fit(est.window(0, 2000))                         # warm-up
    t, fit = _timed(lambda: Subspace(ORDER).fit(est))
    peers = []
    try:
        import pandas as pd
        from nfoursid.nfoursid import NFourSID
        frame = pd.DataFrame({"u": est.u[:, 0], "y": est.y[:, 0]})

        def run():
            n4 = NFourSID(frame, output_columns=["y"], input_columns=["u"], num_block_rows=10)
            n4.subspace_identification()
            return n4.system_identification(rank=ORDER)[0]
        tp, ss = _timed(run, REPEAT_PEER)
        peer = LinearModel("ss", control.ss(ss.a, ss.b, ss.c, ss.d, DT), DT, ("command_V",), ("v_m_per_s",))
        peers.append(_peer("nfoursid N4SID (10 block rows)", tp, fit_percent=_fit_of(peer, val)))
    except Exception as exc:  # noqa: BLE001
        peers.append({"peer": "nfoursid", "figure": None, "note": f"{type(exc).__name__}: {exc}"[:200]})
    try:
        import sippy_unipi
        tp, res = _timed(lambda: sippy_unipi.system_identification(
            est.y[:, 0], est.u[:, 0], "N4SID", SS_fixed_order=ORDER, SS_f=10, SS_p=10, tsample=DT),
            REPEAT_PEER)
        peer = LinearModel("ss", control.ss(res.A, res.B, res.C, res.D, DT), DT, ("command_V",), ("v_m_per_s",))
        peers.append(_peer("SIPPY (sippy-unipi) N4SID (f = p = 10)", tp, fit_percent=_fit_of(peer, val)))
    except Exception as exc:  # noqa: BLE001
        peers.append({"peer": "SIPPY N4SID", "figure": None, "note": f"{type(exc).__name__}: {exc}"[:200]})
    return _record("subspace_100k_samples", t, _fit_of(fit.model_, val), peers)


@contextlib.contextmanager
def _machine_default_threads():
    """The fits with the library's BLAS limit bypassed (its decorated functions unwrapped)."""
    arx_fit, sub_fit = arx_module._fit, Subspace.fit
    arx_module._fit, Subspace.fit = arx_fit.__wrapped__, sub_fit.__wrapped__
    try:
        yield
    finally:
        arx_module._fit, Subspace.fit = arx_fit, sub_fit


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info
    return sorted({lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"})


def bench_threads(repeat: int = REPEAT) -> list[dict]:
    """ARX(4, 4, 1) and N4SID (order 3, default bootstrap) on 100,000 samples: the library's
    default (one BLAS thread inside the fit) against the machine's default BLAS threads,
    ``repeat`` fits each, alternating which goes first."""
    u, y0, noise, _ = _data(2)
    est, _ = _experiments(u, y0 + noise)
    fits = {"arx_441_100k_samples_threads": lambda: ARX(4, 4, 1).fit(est),
            "n4sid_order3_100k_samples_threads": lambda: Subspace(3).fit(est)}
    out = []
    for name, fit in fits.items():
        fit()                                                              # warm-up
        with _machine_default_threads():
            fit()
        runs = {"library": ([], []), "machine": ([], [])}
        for r in range(repeat):
            for mode in (("library", "machine") if r % 2 == 0 else ("machine", "library")):
                with _machine_default_threads() if mode == "machine" else contextlib.nullcontext():
                    t0, c0 = time.perf_counter(), time.process_time()
                    fit()
                    runs[mode][0].append(time.perf_counter() - t0)
                    runs[mode][1].append(time.process_time() - c0)
        ours, peer = spread(*runs["library"]), spread(*runs["machine"])
        out.append({"benchmark": name, "unit": "s", "figure": ours["median"], "spread": ours,
                    "peer": "the same fit with BLAS at the machine's default "
                            f"{_blas_threads()} threads (the library's limit bypassed)",
                    "peer_figure": peer["median"], "peer_spread": peer,
                    "ratio_peer_over_ours": peer["median"] / ours["median"],
                    "cores": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
                    "target": "ratio >= 1 (the library's thread choice is not slower)"})
    return out
