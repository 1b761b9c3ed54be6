"""The residual engine of the grey-box fit: records as arrays, and the weighted simulation
errors of parameter variants with every simulation of one call in one parallel batch
(:func:`tlw.plant.integrate.integrate_batch`). Used by :mod:`tlw.identify.greybox`.

The unknowns x of the fit are theta = log(v / v0) of the p free parameters, followed by
nuisance unknowns of the records' initial states. Each record starts from its own state:

- ``initial="steady"`` (for records that start at rest): the holding steady state (valve
  centred, :func:`tlw.plant.operating.steady_state`) of the parameter variant at the record's
  initial stroke, so the start pressures follow the parameters. The initial stroke is the
  first recorded sample and, when a position is fitted, a nuisance unknown: a start fixed at
  one noisy sample would offset the whole stroke trace.
- ``initial="record"`` (for records that start moving): stroke (first sample), stroke rate
  and both chamber pressures (Savitzky-Golay fits, quadratic over 21 samples, at the first
  sample), all four nuisance unknowns (the stroke only when a position is fitted), spool
  centred. Needs the pressure columns.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter

from tlw.identify.experiment import Experiment, IdentificationError
from tlw.identify.greybox_params import apply_to_params, apply_to_vector
from tlw.plant.errors import ParameterError
from tlw.plant.integrate import STATUS_OK, integrate_batch
from tlw.plant.layout import N_STATES, STATE_NAMES, pack
from tlw.plant.operating import steady_state
from tlw.plant.params import PlantParams
from tlw.plant.standdata import StandData

__all__ = ["OUTPUTS", "NUISANCE", "FAILED", "Records", "ResidualEngine"]

#: Outputs that can be fitted: name -> state index (the encoder channels are the stroke).
OUTPUTS = {"stroke_m": 0, "piston_position_m": 0, "pressure_1_Pa": 2, "pressure_2_Pa": 3}
#: Nuisance unknowns of a record's initial state, by state index: (scale [SI], forward-
#: difference step [-], half-range [-]); the value is the record's plus scale * x. Scales are
#: about one noise sigma (stroke 1 um, pressures 10 kPa; rate 0.1 mm/s), steps one scale (the
#: response is linear in the initial state far beyond that); the ranges allow 1 mm, 0.1 m/s
#: and 1 MPa.
NUISANCE = {0: (1e-6, 1.0, 1e3), 1: (1e-4, 1.0, 1e3), 2: (1e4, 1.0, 1e2), 3: (1e4, 1.0, 1e2)}
#: Residual of a variant that cannot be simulated (least_squares then rejects the step).
FAILED = 1e8
_SG_WINDOW = 21


class Records:
    """The records as arrays: commands padded to a common length, outputs, initial values.

    ``records`` are StandData or Experiment objects, ``outputs`` the fitted channels (keys of
    :data:`OUTPUTS`), ``params0`` the initial parameter set (its stroke range checks the
    records' initial strokes)."""

    def __init__(self, records, outputs: tuple[str, ...], params0: PlantParams):
        if not isinstance(records, (list, tuple)) or not records:
            raise IdentificationError(f"stand_records: expected a non-empty list of StandData or "
                                      f"Experiment, got {type(records).__name__}")
        g = params0.geometry
        self.u, self.y, self.first, rates = [], [], [], []
        for i, rec in enumerate(records):
            u, y, rate, first = _columns(rec, i, outputs, g.stroke_min_m)
            if not g.stroke_min_m <= first[0] <= g.stroke_max_m:
                raise IdentificationError(
                    f"stand_records[{i}]: initial stroke {first[0]:.6g} m outside the cylinder's "
                    f"range [{g.stroke_min_m}, {g.stroke_max_m}] m")
            self.u.append(u)
            self.y.append(y)
            self.first.append(first)
            rates.append(rate)
        if not np.allclose(rates, rates[0], rtol=1e-9):
            raise IdentificationError(f"stand_records: expected one sample rate, got {rates} Hz")
        self.dt = 1.0 / rates[0]
        self.n = [len(u) for u in self.u]
        n_max = max(self.n)
        self.us = np.stack([np.r_[u, np.full(n_max - len(u), u[-1])] for u in self.u])


def _columns(rec, i: int, outputs: tuple[str, ...], stroke_min_m: float):
    """(command (n,), outputs (n, k), sample rate, [stroke0, rate0, p1_0, p2_0]) of a record;
    piston positions are turned into strokes [m]."""
    if isinstance(rec, StandData):
        cols, rate = rec.columns, rec.sample_rate_Hz
        get = rec.__getitem__
    elif isinstance(rec, Experiment):
        cols, rate = rec.input_names + rec.output_names, rec.sample_rate_Hz
        def get(name, rec=rec):
            if name in rec.input_names:
                return rec.u[:, rec.input_names.index(name)]
            return rec.y[:, rec.output_names.index(name)]
    else:
        raise IdentificationError(f"stand_records[{i}]: expected StandData or Experiment, got "
                                  f"{type(rec).__name__}")
    need = ["command_V", *outputs]
    missing = [c for c in need if c not in cols]
    if missing:
        raise IdentificationError(f"stand_records[{i}]: missing column(s) {missing}; has {list(cols)}")
    u = np.asarray(get("command_V"), dtype=float)
    if len(u) < _SG_WINDOW:
        raise IdentificationError(f"stand_records[{i}]: expected at least {_SG_WINDOW} samples, got {len(u)}")
    y = np.column_stack([np.asarray(get(o), dtype=float)
                         + (stroke_min_m if o == "piston_position_m" else 0.0) for o in outputs])
    dt = 1.0 / rate

    def start(name, deriv=0):
        if name not in cols:
            return math.nan
        head = np.asarray(get(name), dtype=float)[:_SG_WINDOW]
        return float(savgol_filter(head, _SG_WINDOW, 2, deriv=deriv, delta=dt, mode="interp")[0])

    pos, shift = ("stroke_m", 0.0) if "stroke_m" in cols else ("piston_position_m", stroke_min_m)
    if pos not in cols:
        raise IdentificationError(f"stand_records[{i}]: expected a position column 'stroke_m' or "
                                  f"'piston_position_m' for the initial stroke; has {list(cols)}")
    first = [float(get(pos)[0]) + shift, start(pos, 1), start("pressure_1_Pa"), start("pressure_2_Pa")]
    return u, y, rate, first


class ResidualEngine:
    """Weighted residuals of parameter variants; every simulation of one call in one batch.

    The unknowns x are theta = log(v / v0) of the p free parameters followed by the nuisance
    unknowns of the records' initial states (:data:`NUISANCE`): x_j moves state ``i`` of
    record ``k`` by ``scale * x_j`` from its value read off the record.

    ``data`` are the :class:`Records`, ``free`` the :class:`FreeParameter` list and
    ``params0`` the initial parameter set; ``weights`` (n_outputs,) [1/unit] weight the
    residuals of the outputs whose state indices are ``state_idx``; ``rtol`` is the
    simulator's relative tolerance, ``initial`` "steady" or "record" (how the initial states
    are formed) and ``fd_step`` the forward-difference step in theta of the Jacobian.
    """

    def __init__(self, data: Records, free, params0: PlantParams, weights: np.ndarray,
                 state_idx: np.ndarray, rtol: float, initial: str, fd_step: float):
        self.data, self.free, self.params0 = data, free, params0
        self.base = pack(params0)
        self.v0 = np.array([f.initial for f in free])
        self.p = len(free)
        self.first = np.array(data.first, dtype=float)          # (n_rec, 4)
        if initial == "record" and not np.all(np.isfinite(self.first)):
            k = int(np.flatnonzero(~np.all(np.isfinite(self.first), axis=1))[0])
            raise IdentificationError(f"stand_records[{k}]: initial='record' needs the columns "
                                      f"'pressure_1_Pa' and 'pressure_2_Pa' for the initial state")
        states = [i for i in (0, 1, 2, 3) if i != 0 or np.any(state_idx == 0)]
        if initial == "steady":
            states = [i for i in states if i == 0]
        #: (record, state, scale, forward-difference step, half-range) of each nuisance unknown
        self.nuisance = [(k, i) + NUISANCE[i] for k in range(len(data.n)) for i in states]
        self.w, self.idx, self.rtol, self.initial = weights, state_idx, rtol, initial
        self.fd_step = fd_step
        self.set_horizon(max(data.n))
        self.n_variants = 0
        self.n_calls = 0
        self._cache: tuple[bytes, np.ndarray] | None = None

    @property
    def n_nuisance(self) -> int:
        return len(self.nuisance)

    def nuisance_names(self) -> tuple[str, ...]:
        return tuple(f"initial {STATE_NAMES[i]} of record {k}" for k, i, *_ in self.nuisance)

    def set_horizon(self, n: int) -> None:
        """Fit only the first n samples of each record from now on."""
        self.n = [min(n, m) for m in self.data.n]
        self.us = np.ascontiguousarray(self.data.us[:, :max(self.n)])
        self.sizes = [m * len(self.idx) for m in self.n]
        self._cache = None

    def values(self, x: np.ndarray) -> np.ndarray:
        """The free parameters [SI] of the unknowns x."""
        return self.v0 * np.exp(x[:self.p])

    def starts(self, x: np.ndarray) -> np.ndarray:
        """(n_rec, 4) stroke, rate, p1, p2 read off the records, moved by the nuisance unknowns
        in ``x``."""
        out = self.first.copy()
        for j, (k, i, scale, *_) in enumerate(self.nuisance):
            out[k, i] += scale * x[self.p + j]
        return out

    def initial_state(self, x: np.ndarray, k: int) -> np.ndarray | None:
        """The initial state (N_STATES,) of record k at the unknowns ``x``; None if there is no
        steady state."""
        s = self.starts(x)[k]
        if self.initial == "record":
            return np.r_[s, np.zeros(N_STATES - 4)]
        try:
            params = apply_to_params(self.params0, self.free, self.values(x))
            return steady_state(params, float(s[0]), 0.0).state()
        except ParameterError:
            return None

    def _simulate(self, jobs) -> list[np.ndarray | None]:
        """Weighted residuals of record k for each job (x, k); None where it fails."""
        ps, y0s, failed = [], [], []
        for x, k in jobs:
            y0 = self.initial_state(x, k)
            ps.append(apply_to_vector(self.base, self.free, self.values(x)))
            failed.append(y0 is None)
            y0s.append(np.r_[self.first[k, :1], np.zeros(N_STATES - 1)] if y0 is None else y0)
        rows = [k for _, k in jobs]
        states, status = integrate_batch(np.array(y0s), self.us[rows], self.data.dt,
                                         np.array(ps), self.rtol)
        self.n_variants += len(jobs)
        self.n_calls += 1
        out = []
        for j, k in enumerate(rows):
            n = self.n[k]
            r = ((states[j, :n][:, self.idx] - self.data.y[k][:n]) * self.w).ravel()
            good = status[j] == STATUS_OK and not failed[j] and np.all(np.isfinite(r))
            out.append(r if good else None)
        return out

    def fun(self, x: np.ndarray) -> np.ndarray:
        """The weighted residuals of all records at the unknowns ``x`` (cached for :meth:`jac`)."""
        parts = self._simulate([(x, k) for k in range(len(self.sizes))])
        r = np.concatenate([np.full(n, FAILED) if q is None else q for q, n in zip(parts, self.sizes)])
        self._cache = (x.tobytes(), r)
        return r

    def jac(self, x: np.ndarray) -> np.ndarray:
        """Jacobian of :meth:`fun` at ``x`` by forward differences, all variants in one batch:
        each free parameter over all records, each nuisance unknown over its own record. The
        base residual comes from the cache (least_squares evaluates fun at a point before its
        Jacobian)."""
        if self._cache is None or self._cache[0] != x.tobytes():
            self.fun(x)
        base = self._cache[1]
        steps = np.r_[np.full(self.p, self.fd_step), [n[3] for n in self.nuisance]]
        jobs, where = [], []
        for i in range(x.size):
            xi = x.copy()
            xi[i] += steps[i]
            for k in (range(len(self.sizes)) if i < self.p else (self.nuisance[i - self.p][0],)):
                jobs.append((xi, k))
                where.append((i, k))
        edges = np.r_[0, np.cumsum(self.sizes)]
        J = np.zeros((base.size, x.size))
        for (i, k), r in zip(where, self._simulate(jobs)):
            lo, hi = edges[k], edges[k + 1]
            J[lo:hi, i] = 0.0 if r is None else (r - base[lo:hi]) / steps[i]
        return J
