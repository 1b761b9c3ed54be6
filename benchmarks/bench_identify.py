"""ARX and subspace fits on 100,000 samples, side by side with established packages.

Data: the tlw plant linearised at mid-stroke (valve command [V] -> piston velocity [m/s], its
three stable modes), discretised at 1 kHz, driven by a PRBS, with white noise on the output
(20 dB below the output's RMS) for the subspace case, and in equation-error form 1/A(q) e
for ARX (also 20 dB below; least squares is then consistent for every package alike). 100,000 samples to estimate,
20,000 more to validate; the fit % is free-run simulation on the validation part, computed
by the same function for every model.

Peers (installed only for the benchmark; each is skipped with a note if missing):
SIPPY (PyPI sippy-unipi) for ARX and N4SID, nfoursid for N4SID.
"""

from __future__ import annotations

import time

import control
import numpy as np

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


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _record(name, ours_t, ours_fit, peers):
    best = min((p for p in peers if p.get("figure") is not None), key=lambda p: p["figure"], default=None)
    return {"benchmark": name, "unit": "s", "figure": ours_t, "fit_percent": ours_fit,
            "peers": peers, "peer_figure": None if best is None else best["figure"],
            "ratio_peer_over_ours": None if best is None else best["figure"] / ours_t,
            "target": "<= 1 s; fit % >= the peers', time <= the peers'"}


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
            est.y[:, 0], est.u[:, 0], "ARX", ARX_orders=[ORDER, ORDER, 0], tsample=DT))
        g = control.tf(np.asarray(res.NUMERATOR, float).ravel(), np.asarray(res.DENOMINATOR, float).ravel(), DT)
        peer = LinearModel("arx", g, DT, ("command_V",), ("v_m_per_s",))
        peers.append({"peer": "SIPPY (sippy-unipi) ARX, LLS", "figure": tp, "fit_percent": _fit_of(peer, val)})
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
        tp, ss = _timed(run)
        peer = LinearModel("ss", control.ss(ss.a, ss.b, ss.c, ss.d, DT), DT, ("command_V",), ("v_m_per_s",))
        peers.append({"peer": "nfoursid N4SID (10 block rows)", "figure": tp, "fit_percent": _fit_of(peer, val)})
    except Exception as exc:  # noqa: BLE001
        peers.append({"peer": "nfoursid", "figure": None, "note": f"{type(exc).__name__}: {exc}"[:200]})
    try:
        import sippy_unipi
        tp, res = _timed(lambda: sippy_unipi.system_identification(
            est.y[:, 0], est.u[:, 0], "N4SID", SS_fixed_order=ORDER, SS_f=10, SS_p=10, tsample=DT))
        peer = LinearModel("ss", control.ss(res.A, res.B, res.C, res.D, DT), DT, ("command_V",), ("v_m_per_s",))
        peers.append({"peer": "SIPPY (sippy-unipi) N4SID (f = p = 10)", "figure": tp, "fit_percent": _fit_of(peer, val)})
    except Exception as exc:  # noqa: BLE001
        peers.append({"peer": "SIPPY N4SID", "figure": None, "note": f"{type(exc).__name__}: {exc}"[:200]})
    return _record("subspace_100k_samples", t, _fit_of(fit.model_, val), peers)
