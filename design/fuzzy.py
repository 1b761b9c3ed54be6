"""A PD-type fuzzy controller of the stroke, as the paper compared (Sec. 4).

Inputs: the error ``e = r - y`` [m] and its rate ``de`` [m/s], normalised by ``error_scale_m``
and ``rate_scale_m_per_s`` and clipped to [-1, 1]; output: a command normalised by
``output_scale_V``. ``n_sets`` (5: NB NS ZE PS PB, or 7: NB NM NS ZE PS PM PB) evenly spaced
sets on each universe, triangular (each reaching zero at its neighbours' peaks) or Gaussian
(sigma half the spacing). The rule table is the diagonal (Toeplitz) table of MacVicar-Whelan
(Int. J. Man-Machine Studies 8, 1976) as used by Mamdani's first fuzzy controllers: rule
(E_i, DE_j) -> U_k with ``k = clip(i + j - c)``, ``c`` the ZE index, i.e. the command grows with
the error and its rate and is zero on the diagonal ``E = -DE`` (Passino & Yurkovich, Fuzzy
Control, 1998, ch. 2).

- ``inference="mamdani-min-max"``: AND = min, implication = min (clipping), aggregation = max,
  defuzzification by the centroid on a 601-point output universe extended by one set spacing
  beyond +-1, so that the extreme sets are whole and a lone PB gives exactly +1 (with
  triangles the output saturates at ``output_scale_V``; Gaussian tails keep it 1-2 % below).
  Min-max-centroid is not monotone in general (Van Broekhoven & De Baets, IEEE Trans. Fuzzy
  Syst. 17(5), 2009): here the surface dips by up to 0.8 % of the output scale where two
  clipped output sets trade places.
- ``inference="sugeno"``: zero-order Takagi-Sugeno, product AND, singletons at the set peaks,
  weighted average (with triangles: the bilinear interpolation of the table on the set peaks,
  exactly ``E + DE`` wherever no rule of the cell is clipped: a linear PD near the diagonal).

**Speed.** The runner calls the controller 1000 times a second and one Mamdani inference is
~0.1 ms of numpy, so the normalised control surface is computed once (0.3 s) on a
``grid_points`` x ``grid_points`` grid and interpolated bilinearly at run time (~2 us). The
default 97 points (steps of 1/48) put every set peak of 5 or 7 sets on a grid line, so the
Sugeno-triangular surface (bilinear between the peaks) is interpolated exactly; at the grid
points the interpolation is the inference itself, between them Mamdani's kinks (from min and
max) leave at most 0.7 % of the output scale, 0.05 % rms.

**Rate.** ``de = -dy/dt`` from the backward difference of the measured stroke through a first-order
low-pass of ``rate_filter_time_s`` (default 10 ms): one 0.5 um quantum in 1 ms is a 0.5 mm/s step
of the raw difference; the filter cuts its rms 4.6-fold. The derivative is on the measurement (no
kick at a reference step). ``integral=True`` adds ``integral_gain_V_per_m_s`` times the integral of
e (conditional integration at saturation): fuzzy PD + I, for the offset.

**Linear equivalent.** Near the origin the surface is ``u ~ E + DE`` (exactly, for Sugeno with
triangles, within one set spacing of the origin), i.e. a PD of ``kp=output_scale_V/error_scale_m``
and ``kd=output_scale_V/rate_scale_m_per_s``: :meth:`FuzzyPD.from_pd_gains` sets the scales from
those. On this plant the P gain is bounded by the resonance (the 6 dB gain margin of a P law:
~3.5 V/m), so a fuzzy PD of sensible scales is a saturating, low-gain P controller near the target; the
leakage creep then leaves an offset of (holding command) / kp (-9 mV / 3 V/m = -3 mm at 2.0 m),
give or take the friction's stick band Fc / K_h = 1.6 mm: the paper's "high accuracy of positioning
is difficult to obtain" holds (measured -2.2 mm, tests/test_fuzzy.py).

**The sequence controller (paper's Fig. 10)** is not a fuzzy law: the text shows its transient
and gives no law. The workbench's reading, a phase-sequenced traverse / brake / fine
positioning controller as positioning practice uses the term, is in :mod:`tlw.design.sequence`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from tlw.design.base import Controller, DeadZoneCompensation, DesignError, saturate
from tlw.plant.axis_labels import axis_label

__all__ = ["FuzzyPD", "SET_LABELS", "diagonal_rule_table"]

#: Linguistic labels of the sets, by their number.
SET_LABELS = {5: ("NB", "NS", "ZE", "PS", "PB"), 7: ("NB", "NM", "NS", "ZE", "PS", "PM", "PB")}
_INFERENCE = ("mamdani-min-max", "sugeno")
_MEMBERSHIP = ("triangular", "gaussian")
_N_OUT = 601


def diagonal_rule_table(n_sets: int) -> np.ndarray:
    """The (n, n) table, n = ``n_sets``, of output-set indices ``clip(i + j - (n - 1)/2, 0, n -
    1)``: rows are the error's sets, columns the rate's (index 0 = NB).

    >>> diagonal_rule_table(5)[:, 2].tolist()    # DE = ZE: the output follows the error
    [0, 1, 2, 3, 4]
    """
    c = (n_sets - 1) // 2
    i, j = np.meshgrid(np.arange(n_sets), np.arange(n_sets), indexing="ij")
    return np.clip(i + j - c, 0, n_sets - 1)


def _memberships(x: np.ndarray, peaks: np.ndarray, kind: str) -> np.ndarray:
    """Degrees of x (...,) in every set, shape (..., n)."""
    h = peaks[1] - peaks[0]
    d = np.abs(np.asarray(x, float)[..., None] - peaks)
    if kind == "triangular":
        return np.maximum(0.0, 1.0 - d / h)
    return np.exp(-0.5 * (d / (0.5 * h)) ** 2)


class FuzzyPD(Controller):
    """Fuzzy PD (optionally + I) on the stroke error (see the module docstring).

    Parameters
    ----------
    error_scale_m, rate_scale_m_per_s : float
        The error [m] and error rate [m/s] that map to the universes' edges (+-1).
    output_scale_V : float
        The command [V] at the output universe's edge: the fuzzy part's saturation.
    sample_time_s : float
        Controller sample time [s].
    n_sets : {5, 7}
    membership : {"triangular", "gaussian"}
    inference : {"mamdani-min-max", "sugeno"}
    defuzz : {"centroid"}
        Mamdani: centroid of the aggregated set; Sugeno: the weighted average of the
        singletons (their centroid).
    integral : bool
        Add ``integral_gain_V_per_m_s`` times the integral of the error.
    integral_gain_V_per_m_s : float
        [V/(m s)]; needs ``integral=True``.
    rate_filter_time_s : float
        Time constant of the rate's low-pass [s] (0: the raw difference).
    dead_zone : bool
        Add the inverse of the amplifier's dead zone (``dead_zone_V``) to the command.
    dead_zone_V, command_limit_V : float
        The amplifier's dead zone [V] (the paper's plant: 0.3) and the command limit [V].
    dead_zone_threshold_V : float
        Inner ramp of the dead-zone inverse [V]. 1 mV, not the base's 10 mV: without integral
        action the piston comes to rest where the fuzzy command equals the holding command
        against the leakage creep (-9 / -5 mV after the inverse at nominal / twice the mass),
        inside a 10 mV ramp, whose 31-fold slope there made the loop cycle (1 mm peak to peak
        at twice the mass).
    grid_points : int
        Points per axis of the precomputed surface (odd, so that 0 is a grid point).
    """

    name = "fuzzy PD"

    def __init__(self, *, error_scale_m: float, rate_scale_m_per_s: float, output_scale_V: float,
                 sample_time_s: float, n_sets: int = 5, membership: str = "triangular",
                 inference: str = "mamdani-min-max", defuzz: str = "centroid",
                 integral: bool = False, integral_gain_V_per_m_s: float = 0.0,
                 rate_filter_time_s: float = 0.01, dead_zone: bool = True,
                 dead_zone_V: float = 0.3, dead_zone_threshold_V: float = 1e-3,
                 command_limit_V: float = 10.0, grid_points: int = 97) -> None:
        super().__init__(sample_time_s, command_limit_V)
        for key, val in (("error_scale_m", error_scale_m), ("rate_scale_m_per_s", rate_scale_m_per_s),
                         ("output_scale_V", output_scale_V)):
            if not (math.isfinite(val) and val > 0):
                raise DesignError(f"{key}: expected a positive scale, got {val}")
        if n_sets not in SET_LABELS:
            raise DesignError(f"n_sets: expected 5 or 7, got {n_sets!r}")
        if membership not in _MEMBERSHIP:
            raise DesignError(f"membership: expected one of {_MEMBERSHIP}, got {membership!r}")
        if inference not in _INFERENCE:
            raise DesignError(f"inference: expected one of {_INFERENCE}, got {inference!r}")
        if defuzz != "centroid":
            raise DesignError(f"defuzz: expected 'centroid', got {defuzz!r}")
        if not (math.isfinite(integral_gain_V_per_m_s) and integral_gain_V_per_m_s >= 0):
            raise DesignError(f"integral_gain_V_per_m_s: expected a gain >= 0, got {integral_gain_V_per_m_s}")
        if integral_gain_V_per_m_s > 0 and not integral:
            raise DesignError("integral_gain_V_per_m_s: set integral=True to use an integral gain")
        if not (math.isfinite(rate_filter_time_s) and rate_filter_time_s >= 0):
            raise DesignError(f"rate_filter_time_s: expected a time >= 0 s, got {rate_filter_time_s}")
        if not (math.isfinite(dead_zone_threshold_V) and dead_zone_threshold_V > 0):
            raise DesignError(f"dead_zone_threshold_V: expected a positive ramp, got {dead_zone_threshold_V}")
        if not (0 <= dead_zone_V < command_limit_V):
            raise DesignError(f"dead_zone_V: expected 0 <= width < {command_limit_V} V, got {dead_zone_V}")
        if isinstance(grid_points, bool) or not isinstance(grid_points, (int, np.integer)) \
                or grid_points < 3 or grid_points % 2 == 0:
            raise DesignError(f"grid_points: expected an odd integer >= 3, got {grid_points!r}")
        self.error_scale_m = float(error_scale_m)
        self.rate_scale_m_per_s = float(rate_scale_m_per_s)
        self.output_scale_V = float(output_scale_V)
        self.n_sets, self.membership, self.inference, self.defuzz = int(n_sets), membership, inference, defuzz
        self.integral = bool(integral)
        self.integral_gain_V_per_m_s = float(integral_gain_V_per_m_s)
        self.rate_filter_time_s = float(rate_filter_time_s)
        self.grid_points = int(grid_points)
        self.rule_table = diagonal_rule_table(self.n_sets)
        self.rule_table.setflags(write=False)
        self._peaks = np.linspace(-1.0, 1.0, self.n_sets)
        h = self._peaks[1] - self._peaks[0]
        self._z = np.linspace(-1.0 - h, 1.0 + h, _N_OUT)
        self._out_mf = _memberships(self._z, self._peaks, membership)          # (N_OUT, n)
        self._grid = np.linspace(-1.0, 1.0, self.grid_points)
        self._surface = self._infer_normalised(*np.meshgrid(self._grid, self._grid, indexing="ij"))
        self._surface.setflags(write=False)
        self._alpha = self.rate_filter_time_s / (self.rate_filter_time_s + self.sample_time_s)
        self._dzc = DeadZoneCompensation(dead_zone_V if dead_zone else 0.0,
                                         dead_zone_threshold_V)
        self._reset()

    @classmethod
    def from_pd_gains(cls, kp_V_per_m: float, kd_V_s_per_m: float, *, output_scale_V: float,
                      sample_time_s: float, **kwargs: Any) -> "FuzzyPD":
        """The fuzzy PD whose slope at the origin is the PD ``kp e + kd de`` (``kp_V_per_m``
        [V/m], ``kd_V_s_per_m`` [V s/m]), saturating at ``output_scale_V``, called every
        ``sample_time_s`` [s]; ``kwargs`` are further settings of the class."""
        if not (kp_V_per_m > 0 and kd_V_s_per_m > 0):
            raise DesignError(f"kp_V_per_m, kd_V_s_per_m: expected positive gains, got "
                              f"{kp_V_per_m}, {kd_V_s_per_m}")
        return cls(error_scale_m=output_scale_V / kp_V_per_m,
                   rate_scale_m_per_s=output_scale_V / kd_V_s_per_m,
                   output_scale_V=output_scale_V, sample_time_s=sample_time_s, **kwargs)

    # -- inference ---------------------------------------------------------------------------
    def _infer_normalised(self, E: np.ndarray, DE: np.ndarray) -> np.ndarray:
        """Direct inference on normalised inputs (clipped to [-1, 1]); output in [-1, 1]."""
        E, DE = np.broadcast_arrays(np.clip(np.asarray(E, float), -1, 1),
                                    np.clip(np.asarray(DE, float), -1, 1))
        me = _memberships(E, self._peaks, self.membership).reshape(-1, self.n_sets)
        md = _memberships(DE, self._peaks, self.membership).reshape(-1, self.n_sets)
        table = self.rule_table.reshape(-1)
        out = np.empty(me.shape[0])
        for a in range(0, out.size, 256):                      # chunks bound the (P, N_OUT, n) temporaries
            e, d = me[a:a + 256], md[a:a + 256]
            if self.inference == "sugeno":
                w = (e[:, :, None] * d[:, None, :]).reshape(e.shape[0], -1)
                out[a:a + 256] = w @ self._peaks[table] / w.sum(axis=1)
                continue
            w = np.minimum(e[:, :, None], d[:, None, :]).reshape(e.shape[0], -1)   # rule strengths
            strength = np.stack([w[:, table == k].max(axis=1) for k in range(self.n_sets)], axis=1)
            agg = np.max(np.minimum(self._out_mf[None], strength[:, None, :]), axis=2)   # (P, N_OUT)
            out[a:a + 256] = agg @ self._z / agg.sum(axis=1)
        return out.reshape(E.shape)

    def infer(self, error_m, rate_m_per_s) -> np.ndarray:
        """Direct inference (slow): the fuzzy part's command [V] for an error ``error_m`` [m] and
        rate ``rate_m_per_s`` [m/s]."""
        return self.output_scale_V * self._infer_normalised(
            np.asarray(error_m, float) / self.error_scale_m,
            np.asarray(rate_m_per_s, float) / self.rate_scale_m_per_s)

    def surface_at(self, error_m: float, rate_m_per_s: float) -> float:
        """The bilinear interpolation of the precomputed surface [V] (what each sample uses) at
        the error ``error_m`` [m] and rate ``rate_m_per_s`` [m/s]."""
        g = self.grid_points - 1
        x = (min(max(error_m / self.error_scale_m, -1.0), 1.0) + 1.0) * 0.5 * g
        y = (min(max(rate_m_per_s / self.rate_scale_m_per_s, -1.0), 1.0) + 1.0) * 0.5 * g
        i, j = min(int(x), g - 1), min(int(y), g - 1)
        fx, fy = x - i, y - j
        s = self._surface
        return self.output_scale_V * ((1 - fx) * ((1 - fy) * s[i, j] + fy * s[i, j + 1])
                                      + fx * ((1 - fy) * s[i + 1, j] + fy * s[i + 1, j + 1]))

    def control_surface(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(error grid [m] (g,), rate grid [m/s] (g,), command [V] (g, g) indexed [error, rate])."""
        return (self._grid * self.error_scale_m, self._grid * self.rate_scale_m_per_s,
                self.output_scale_V * np.array(self._surface))

    def plot_surface(self) -> Figure:
        """The control surface as a filled contour map, with the rule table's diagonal."""
        e, de, u = self.control_surface()
        fig = Figure(figsize=(6.0, 4.8), layout="constrained")
        ax = fig.subplots()
        cs = ax.contourf(e * 1e3, de * 1e3, u.T, levels=21, cmap="RdBu_r")
        fig.colorbar(cs, ax=ax, label=axis_label("command_V"))
        ax.contour(e * 1e3, de * 1e3, u.T, levels=[0.0], colors="k", linewidths=0.8)
        ax.set_xlabel("error e [mm]")
        ax.set_ylabel("error rate de/dt [mm/s]")
        ax.set_title(f"fuzzy PD, {self.n_sets} sets, {self.membership}, {self.inference}")
        return fig

    # -- the law -----------------------------------------------------------------------------
    def _reset(self) -> None:
        self._y_prev = math.nan
        self._rate = 0.0
        self._integral_V = 0.0

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        y = float(measurement[0])
        if math.isfinite(self._y_prev):
            raw = -(y - self._y_prev) / self.sample_time_s        # de/dt for a constant reference
            self._rate = self._alpha * self._rate + (1.0 - self._alpha) * raw
        self._y_prev = y
        e = reference_m - y
        limit = self.command_limit_V - self._dzc.width_V
        u = self.surface_at(e, self._rate) + self._integral_V
        if self.integral and (abs(u) < limit or u * e < 0):
            self._integral_V += self.integral_gain_V_per_m_s * self.sample_time_s * e
        return self._dzc(saturate(u, limit))

    def describe(self) -> dict[str, Any]:
        return {**super().describe(), "error_scale_m": self.error_scale_m,
                "rate_scale_m_per_s": self.rate_scale_m_per_s, "output_scale_V": self.output_scale_V,
                "n_sets": self.n_sets, "labels": list(SET_LABELS[self.n_sets]),
                "membership": self.membership, "inference": self.inference, "defuzz": self.defuzz,
                "rule_table": self.rule_table.tolist(), "integral": self.integral,
                "integral_gain_V_per_m_s": self.integral_gain_V_per_m_s,
                "rate_filter_time_s": self.rate_filter_time_s, "grid_points": self.grid_points,
                "dead_zone_V": self._dzc.width_V}
