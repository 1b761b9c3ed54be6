"""Loop-shaping tuner of the discrete PID: MATLAB's ``pidtune`` for a target phase margin.

At a candidate crossover wc :func:`tune_pid` solves C(e^{j wc h}) G(e^{j wc h}) = exp(j(-180 deg +
PM)) for the gains (PI: kp and ki from the real and imaginary parts; PID: Ti = ratio * Td, Td from
the phase, kp from the magnitude). A design is kept if its closed loop is stable, the integral zero
ki/kp is at least ``integral_zero_fraction`` x wc (0.2; 0 under the default crossover choice), the
phase margin holds at every gain crossover and both gain margins (increase and, for conditionally
stable loops, reduction) are at least ``gain_margin_dB``. Candidates: 40 per decade; a PID also
searches Ti/Td over 2..100. G is the ZOH discretisation ``design_model.sys_d``: the hold's
half-sample delay is in the loop.

Which crossover (``crossover=``):

* ``"max-integral"`` (default): the kept design with the largest integral gain ki, i.e. the smallest
  integrated error IE = 1/ki after a unit step load disturbance at the plant input (the criterion
  of the MIGO design of Astrom & Hagglund, *Advanced PID Control*, 2006), refined between
  the grid neighbours (bounded maximisation, or bisection to the edge of the kept designs when the
  maximum lies beyond it). MathWorks publishes only that the crossover is "chosen based on the
  plant dynamics" for a 60 deg phase margin (doc pages "pidtune", "PID Tuning Algorithm"); this
  rule is fitted to its published example: the doc page "PID Controller Design at the Command
  Line" (also the first example of the "pidtune" page), ``pidtune(zpk([],[-1 -1 -1],1),'PI')`` ->
  Kp = 1.14, Ki = 0.454, CrossoverFrequency 0.5205 rad/s, PM 60 deg. At PM 60 deg ki(wc) has an
  interior maximum on 1/(s+1)^3 at wc = 0.525 rad/s (Kp 1.154, Ki 0.4542): crossover +0.9 %, Kp
  +1.2 %, Ki +0.0 % from MATLAB's. It is the only published default-crossover result found; the
  same pages' fixed-crossover results (PI and PIDF at wc = 1 rad/s) check the gain solver only.
  MATLAB's Ti/Td choice for a PID is not reproduced (its PIDF at wc = 1 has Ti/Td = 4.37, N = 72;
  give ``ti_td_ratio`` and ``derivative_filter_N`` to match it).
* ``"fastest"``: the largest kept crossover (bisection to the edge). Without the integral-zero
  limit its design would be a P controller (ki -> 0); on 1/(s+1)^3 that limit binds (wc 0.73).

On the valve-controlled axis (an integrator with velocity gain Kv and a hydraulic resonance w0 ~
26 rad/s of damping zeta ~ 0.03) ki grows as wc^2 (ki = kp tan 30 deg wc, kp ~ wc/Kv) until the gain
margin, set by the resonance peak 1/(2 zeta) ~ 25 dB, binds: |L(j w0)| ~ (wc/w0)/(2 zeta) <= 1/2
puts the crossover near zeta w0 ~ 0.8 rad/s, thirty times below the resonance, so both rules give
the same PI (wc 0.89 rad/s, PM 60 deg, GM 6.0 dB). Derivative action only raises the controller's
gain at w0, so the PID search ends at Ti/Td = 100, no faster than the PI; a faster loop needs
damping of the resonance (pressure feedback).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from scipy.optimize import brentq, minimize_scalar

from tlw.design.base import DeadZoneCompensation, DesignError
from tlw.design.pid import PID
from tlw.design.plant_model import DesignModel
from tlw.plant.validate import finite_or_none

__all__ = ["CROSSOVER_RULES", "PIDTuning", "tune_pid"]

#: Ti/Td ratios searched by a PID tuning (4: the two zeros of the ideal PID coincide, Z-N's ratio).
_TI_TD_RATIOS = (2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 25.0, 50.0, 100.0)

#: Rules choosing the crossover when none (and no bandwidth) is requested: see the module docstring.
CROSSOVER_RULES = ("max-integral", "fastest")


@dataclass(frozen=True)
class PIDTuning:
    """What :func:`tune_pid` achieved on the discrete linear loop L = C G (margins on a 3000-point
    grid from 1/30 of the lowest candidate crossover to Nyquist, crossings refined).

    Attributes
    ----------
    kind, rule : str
        "pi" or "pid"; the crossover rule that chose the design.
    crossover_rad_per_s, phase_margin_deg : float
        The gain crossover with the smallest phase margin [rad/s], and that margin (min over
        the gain crossovers of 180 - |arg L|) [deg].
    gain_margin_dB, phase_crossover_rad_per_s : float
        Gain increase to instability [dB] (inf: no phase crossover) and where (nan: none)
        [rad/s].
    gain_reduction_margin_dB : float
        Gain decrease to instability [dB] (inf: not conditionally stable).
    bandwidth_rad_per_s : float
        Where the closed loop |T| is down 3 dB [rad/s] (nan: not on the grid).
    closed_loop_poles : tuple of complex
        Poles of the closed loop, z-plane.
    target_phase_margin_deg, target_gain_margin_dB : float
        The targets [deg, dB].
    ti_td_ratio : float or None
        Ti / Td of a PID.
    """

    kind: str
    rule: str
    crossover_rad_per_s: float        # the gain crossover with the smallest phase margin
    phase_margin_deg: float           # min over the gain crossovers of 180 - |arg L|
    gain_margin_dB: float             # gain increase to instability (inf: no phase crossover)
    phase_crossover_rad_per_s: float  # where that is (nan: none)
    gain_reduction_margin_dB: float   # gain decrease to instability (inf: not conditionally stable)
    bandwidth_rad_per_s: float        # closed loop |T| down 3 dB (nan: not on the grid)
    closed_loop_poles: tuple[complex, ...]  # z-plane
    target_phase_margin_deg: float
    target_gain_margin_dB: float
    ti_td_ratio: float | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-able (inf and nan as None, poles as [re, im])."""
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k, v in d.items():
            if isinstance(v, float):
                d[k] = finite_or_none(v)
        d["closed_loop_poles"] = [[p.real, p.imag] for p in self.closed_loop_poles]
        return d


@dataclass(frozen=True)
class _Plant:
    """A discrete SISO state space and its exact frequency response G(e^{jwh})."""

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: float
    h: float

    def __call__(self, w) -> np.ndarray:
        w = np.atleast_1d(np.asarray(w, float))
        m = np.exp(1j * w * self.h)[:, None, None] * np.eye(self.a.shape[0]) - self.a
        return (self.c @ np.linalg.solve(m, np.broadcast_to(self.b, (len(w),) + self.b.shape)))[:, 0, 0] + self.d


def _margins(loop, w: np.ndarray) -> tuple[float, float, float, float, float]:
    """(PM [deg], gain-increase GM [dB], gain-reduction GM [dB], wc, wp [rad/s]) of
    ``loop(w) -> L(e^{jwh})``: crossings located on the grid ``w``, refined by Brent's method."""
    lw = loop(w)
    lg = np.log(w)
    pm, wc = math.inf, math.nan
    mag = np.log(np.abs(lw))
    for i in np.flatnonzero(np.sign(mag[:-1]) != np.sign(mag[1:])):
        x = math.exp(brentq(lambda s: math.log(abs(loop(math.exp(s))[0])), lg[i], lg[i + 1], xtol=1e-13))
        m = 180.0 - abs(math.degrees(np.angle(loop(x)[0])))
        pm, wc = (m, x) if m < pm else (pm, wc)
    up, low, wp = math.inf, math.inf, math.nan
    im = lw.imag
    for i in np.flatnonzero((np.sign(im[:-1]) != np.sign(im[1:])) & ((lw.real[:-1] < 0) | (lw.real[1:] < 0))):
        x = math.exp(brentq(lambda s: loop(math.exp(s))[0].imag, lg[i], lg[i + 1], xtol=1e-13))
        lx = loop(x)[0]
        if lx.real < 0:
            g = -20.0 * math.log10(abs(lx))
            if g >= 0 and g < up:
                up, wp = g, x
            low = min(low, -g) if g < 0 else low
    return pm, up, low, wc, wp


# ------------------------------------------------------------------- tuning
def _plant_of(design_model, sample_time_s):
    if isinstance(design_model, DesignModel):
        sys, limit, dz = design_model.sys_d, design_model.command_limit_V, design_model.dead_zone_V
    elif isinstance(design_model, control.LTI):
        sys, limit, dz = design_model, None, 0.0
        if sys.isctime():
            if sample_time_s is None:
                raise DesignError("sample_time_s: expected a sample time for a continuous plant, got None")
            sys = control.c2d(control.ss(sys), sample_time_s, "zoh")
    else:
        raise DesignError(f"design_model: expected a DesignModel or a python-control system, got "
                          f"{type(design_model).__name__}")
    sys = control.ss(sys)
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise DesignError(f"design_model: expected one input and one output, got {sys.ninputs} -> {sys.noutputs}")
    if sample_time_s is not None and not np.isclose(sys.dt, sample_time_s, rtol=1e-9):
        raise DesignError(f"sample_time_s: expected the model's {sys.dt} s, got {sample_time_s} "
                          "(resample with DesignModel.with_sample_time)")
    return (_Plant(np.asarray(sys.A, float), np.asarray(sys.B, float), np.asarray(sys.C, float),
                   float(np.asarray(sys.D)[0, 0]), float(sys.dt)), limit, dz)


def _solve(kind, gz, w, h, pm_deg, n_filter, ratio):
    """Gains (kp, ki, kd) putting C(e^{jwh}) G = exp(j(-180+PM)) at w, or None."""
    target = np.exp(1j * math.radians(pm_deg - 180.0)) / gz
    z = np.exp(1j * w * h)
    q = h / (z - 1.0)
    if kind == "pi":
        ki = target.imag / q.imag
        kp = target.real - ki * q.real
        return (kp, ki, 0.0) if kp > 0 and ki > 0 else None

    def bracket(td):
        tf = td / n_filter
        return 1.0 + q / (ratio * td) + td / (tf + h) * (z - 1.0) / (z - tf / (tf + h))

    tds = np.logspace(-3, 3, 121) / w
    ph = np.angle(bracket(tds) / target)
    hits = np.flatnonzero((ph[:-1] < 0) & (ph[1:] >= 0) & (ph[1:] - ph[:-1] < math.pi))
    if not len(hits):
        return None
    i = hits[0]  # the smallest Td: the least derivative action
    td = math.exp(brentq(lambda s: np.angle(bracket(math.exp(s)) / target), math.log(tds[i]),
                         math.log(tds[i + 1]), xtol=1e-14))
    kp = abs(target) / abs(bracket(td))
    return kp, kp / (ratio * td), kp * td


def _closed_loop_poles(plant: _Plant, ctl: PID) -> np.ndarray:
    a, b, c, d = plant.a, plant.b, plant.c, plant.d
    ac, bc, cc, dc = ctl._ss()
    dc = float(dc[0, 0])
    g = 1.0 / (1.0 + dc * d)
    top = np.hstack([a - g * dc * b @ c, g * b @ cc])
    bot = np.hstack([-bc @ c + g * d * dc * bc @ c, ac - g * d * bc @ cc])
    return np.linalg.eigvals(np.vstack([top, bot]))


@dataclass(frozen=True)
class _Design:
    ctl: PID
    ratio: float | None
    pm: float
    gm: float
    gm_low: float
    wc: float
    wp: float
    poles: np.ndarray


class _Tuner:
    """Designs at one crossover and their checks; the grids of candidates and of the margins."""

    def __init__(self, plant, kind, pm, gm, n_filter, zero_fraction, search_range):
        self.plant, self.kind, self.pm, self.gm, self.n, self.frac = plant, kind, pm, gm, n_filter, zero_fraction
        h = plant.h
        lo, hi = search_range if search_range is not None else (0.8e-6 * math.pi / h, 0.5 * math.pi / h)
        if not (0 < lo < hi < math.pi / h):
            raise DesignError(f"search_range_rad_per_s: expected 0 < low < high < pi/h = {math.pi / h:.4g}, "
                              f"got ({lo}, {hi})")
        self.candidates = np.logspace(math.log10(lo), math.log10(hi), int(40 * math.log10(hi / lo)) + 2)
        self.grid = np.logspace(math.log10(lo / 30), math.log10(math.pi / h * 0.999), 3000)
        self.g_grid = plant(self.grid)

    def gains(self, w, ratio):
        """(PID, "") of a stable loop with the phase margin at w and the integral zero allowed, or
        (None, why not)."""
        g = _solve(self.kind, self.plant(w)[0], w, self.plant.h, self.pm, self.n, ratio)
        if g is None:
            return None, "the phase margin needs negative gains"
        if g[1] < self.frac * w * g[0]:
            return None, (f"integral zero ki/kp = {g[1] / g[0]:.3g} rad/s below {self.frac} x crossover "
                          "(integral action vanishing)")
        ctl = PID(*g, sample_time_s=self.plant.h, derivative_filter_N=self.n, anti_windup=None)
        poles = _closed_loop_poles(self.plant, ctl)
        if np.max(np.abs(poles)) >= 1.0:
            return None, f"closed loop unstable (|z| = {np.max(np.abs(poles)):.6g})"
        return (ctl, poles), ""

    def design(self, w, ratio):
        """(_Design, "") meeting every target at crossover w, or (None, why not)."""
        got, why = self.gains(w, ratio)
        if got is None:
            return None, why
        ctl, poles = got
        pm, up, low, wc, wp = _margins(lambda x: ctl.frequency_response(x) * self.plant(x), self.grid)
        if pm < self.pm - 1e-6:
            return None, f"phase margin {pm:.3g} deg at {wc:.4g} rad/s < {self.pm} deg"
        if up < self.gm:
            return None, f"gain margin {up:.3g} dB at {wp:.4g} rad/s < {self.gm} dB"
        if low < self.gm:
            return None, f"gain reduction margin {low:.3g} dB < {self.gm} dB (conditionally stable)"
        return _Design(ctl, ratio, pm, up, low, wc, wp, poles), ""

    def best(self, w, ratios):
        """The design with the largest gain margin over the ratios at w, or (None, why not)."""
        out, why = None, ""
        for r in ratios:
            d, msg = self.design(w, r)
            if d is not None and (out is None or d.gm > out.gm):
                out = d
            why = why or msg
        return out, why

    def bandwidth(self, ctl):
        """Closed-loop -3 dB bandwidth [rad/s] (first drop of |T| below |T(0)|/sqrt 2; nan: none)."""
        lw = ctl.frequency_response(self.grid) * self.g_grid
        t = 20 * np.log10(np.abs(lw / (1.0 + lw)))
        t = t - t[0] + 10 * math.log10(2.0)
        i = np.flatnonzero(t < 0)
        if not len(i) or i[0] == 0:
            return math.nan
        i, lg = i[0], np.log(self.grid)
        return float(np.exp(lg[i - 1] + (lg[i] - lg[i - 1]) * t[i - 1] / (t[i - 1] - t[i])))


def tune_pid(design_model: DesignModel | control.LTI, *, kind: str = "pi", phase_margin_deg: float = 60.0,
             crossover_rad_per_s: float | None = None, bandwidth_rad_per_s: float | None = None,
             crossover: str = "max-integral", gain_margin_dB: float = 6.0,
             derivative_filter_N: float = 10.0, ti_td_ratio: float | None = None,
             integral_zero_fraction: float | None = None, setpoint_weight_b: float = 1.0,
             setpoint_weight_c: float = 0.0, anti_windup: str | None = "back-calculation",
             dead_zone: DeadZoneCompensation | None | str = "model", sample_time_s: float | None = None,
             command_limit_V: float | None = None,
             search_range_rad_per_s: tuple[float, float] | None = None) -> PID:
    """A PI or PID meeting a phase margin at a crossover (the rule: see the module docstring).

    Parameters
    ----------
    design_model : DesignModel or control.LTI
        The plant, command [V] -> stroke [m]; a continuous LTI is discretised (ZOH) at
        ``sample_time_s``.
    kind : {"pi", "pid"}
    phase_margin_deg : float
        Target phase margin [deg], met exactly at the crossover and at least at any other.
    crossover_rad_per_s, bandwidth_rad_per_s : float, optional
        Target gain crossover, or closed-loop -3 dB bandwidth [rad/s] (at most one); default: the
        crossover chosen by the rule ``crossover``.
    crossover : {"max-integral", "fastest"}
        Without a target: "max-integral" (MATLAB ``pidtune``'s choice, fitted to its published
        example) takes the design with the largest integral gain ki, "fastest" the largest
        crossover; both among the stable loops meeting every target.
    gain_margin_dB : float
        Minimum gain margin [dB].
    ti_td_ratio : float, optional
        PID only: Ti / Td; default: searched over 2..100 (the design the crossover rule picks; at
        a requested crossover or bandwidth the largest GM).
    integral_zero_fraction : float, optional
        The integral zero ki/kp must lie at or above this fraction of the crossover (Ti <= 1/(f wc));
        without it the "fastest" design meeting the phase margin is a P controller (ki -> 0). 0: off.
        Default: 0 for the "max-integral" choice (it maximises ki itself), else 0.2.
    derivative_filter_N, setpoint_weight_b, setpoint_weight_c, anti_windup
        Passed to :class:`~tlw.design.pid.PID`.
    dead_zone : DeadZoneCompensation, None or "model"
        "model": the inverse of the design model's dead zone (none for a bare LTI).
    sample_time_s : float, optional
        Sample time [s]; default the design model's (needed for a continuous LTI).
    command_limit_V : float, optional
        Default: the design model's (10 V for a bare LTI).
    search_range_rad_per_s : (float, float), optional
        Candidate crossovers [rad/s]; default 0.8e-6 pi/h .. 0.5 pi/h.

    Returns
    -------
    PID
        With ``tuning_`` (:class:`PIDTuning`): achieved crossover, margins, closed-loop poles.

    Raises
    ------
    DesignError
        If no stable design meets the targets (the message says which one failed).
    """
    if kind not in ("pi", "pid"):
        raise DesignError(f"kind: expected 'pi' or 'pid', got {kind!r}")
    if not (0 < phase_margin_deg < 180):
        raise DesignError(f"phase_margin_deg: expected 0 < PM < 180, got {phase_margin_deg}")
    if crossover_rad_per_s is not None and bandwidth_rad_per_s is not None:
        raise DesignError("crossover_rad_per_s, bandwidth_rad_per_s: expected at most one target, got both")
    if ti_td_ratio is not None and not (np.isfinite(ti_td_ratio) and ti_td_ratio > 0):
        raise DesignError(f"ti_td_ratio: expected a positive ratio, got {ti_td_ratio}")
    if crossover not in CROSSOVER_RULES:
        raise DesignError(f"crossover: expected one of {', '.join(map(repr, CROSSOVER_RULES))}, "
                          f"got {crossover!r}")
    if integral_zero_fraction is None:
        picks = crossover_rad_per_s is None and bandwidth_rad_per_s is None and crossover == "max-integral"
        integral_zero_fraction = 0.0 if picks else 0.2
    if not (np.isfinite(integral_zero_fraction) and integral_zero_fraction >= 0):
        raise DesignError(f"integral_zero_fraction: expected a fraction >= 0, got {integral_zero_fraction}")
    plant, limit, dz_width = _plant_of(design_model, sample_time_s)
    tuner = _Tuner(plant, kind, float(phase_margin_deg), float(gain_margin_dB), float(derivative_filter_N),
                   float(integral_zero_fraction), search_range_rad_per_s)
    ratios = (None,) if kind == "pi" else ((ti_td_ratio,) if ti_td_ratio is not None else _TI_TD_RATIOS)
    targets = f"phase margin {phase_margin_deg} deg, gain margin {gain_margin_dB} dB"
    if crossover_rad_per_s is not None:
        w = float(crossover_rad_per_s)
        if not (0 < w < math.pi / plant.h):
            raise DesignError(f"crossover_rad_per_s: expected 0 < wc < pi/h = {math.pi / plant.h:.4g}, got {w}")
        found, why = tuner.best(w, ratios)
        if found is None:
            raise DesignError(f"crossover {w:.4g} rad/s with {targets}: {why}")
        rule = "at the requested crossover"
    elif bandwidth_rad_per_s is not None:
        found, rule = _for_bandwidth(tuner, ratios, float(bandwidth_rad_per_s), targets), "at the requested bandwidth"
    elif crossover == "fastest":
        found, rule = _fastest(tuner, ratios, targets), "at the largest crossover meeting every target"
    else:
        found, rule = _max_integral(tuner, ratios, targets), "with the largest integral gain meeting every target"
    ctl = found.ctl
    dz = (DeadZoneCompensation(dz_width) if dz_width > 0 else None) if dead_zone == "model" else dead_zone
    lim = command_limit_V if command_limit_V is not None else (limit if limit is not None else 10.0)
    out = PID(ctl.kp, ctl.ki, ctl.kd, sample_time_s=plant.h, derivative_filter_N=derivative_filter_N,
              setpoint_weight_b=setpoint_weight_b, setpoint_weight_c=setpoint_weight_c,
              anti_windup=anti_windup, command_limit_V=lim, dead_zone=dz)
    out.tuning_ = PIDTuning(kind, f"{kind} {rule}, integral zero >= {integral_zero_fraction} x crossover",
                            found.wc, found.pm, found.gm, found.wp, found.gm_low, tuner.bandwidth(ctl),
                            tuple(complex(p) for p in found.poles), float(phase_margin_deg),
                            float(gain_margin_dB), found.ratio)
    return out


def _fastest(tuner: _Tuner, ratios, targets):
    """Scan the candidates downwards; bisect between the first feasible one and the one above."""
    cands = tuner.candidates
    for k in range(len(cands) - 1, -1, -1):
        found, why = tuner.best(cands[k], ratios)
        if found is not None:
            break
    else:
        raise DesignError(f"{targets}: no stable design with crossover between {cands[0]:.3g} and "
                          f"{cands[-1]:.3g} rad/s (at the lowest: {why})")
    d = found
    if k + 1 < len(cands):
        lo, hi = math.log(cands[k]), math.log(cands[k + 1])
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            dm, _msg = tuner.design(math.exp(mid), d.ratio)
            lo, hi, d = (mid, hi, dm) if dm is not None else (lo, mid, d)
    return d


def _max_integral(tuner: _Tuner, ratios, targets):
    """The kept design with the largest ki: grid candidates in order of falling ki (the gains are
    cheap, the margins not), then a bounded maximisation of ki between the winner's neighbours, or,
    if that maximum is not kept, bisection from the winner to the edge of the kept designs."""
    cands, plant = tuner.candidates, tuner.plant

    def ki(w, r):
        g = _solve(tuner.kind, plant(w)[0], w, plant.h, tuner.pm, tuner.n, r)
        return g[1] if g is not None and g[1] >= tuner.frac * w * g[0] else 0.0   # 0: none allowed

    ranked = sorted(((ki(w, r), k, i) for i, r in enumerate(ratios) for k, w in enumerate(cands)),
                    reverse=True)
    found, why = None, ""
    for val, k, i in ranked:
        if val <= 0.0:
            break
        found, msg = tuner.design(cands[k], ratios[i])
        if found is not None:
            break
        why = why or f"at the largest integral gain, {cands[k]:.4g} rad/s: {msg}"
    if found is None:
        why = why or "positive gains with the integral zero allowed meet the phase margin nowhere"
        raise DesignError(f"{targets}: no stable design with crossover between {cands[0]:.3g} and "
                          f"{cands[-1]:.3g} rad/s ({why})")
    r = found.ratio
    lo, hi = math.log(cands[max(k - 1, 0)]), math.log(cands[min(k + 1, len(cands) - 1)])
    x = minimize_scalar(lambda s: -ki(math.exp(s), r), bounds=(lo, hi), method="bounded",
                        options={"xatol": 1e-9}).x
    best, _msg = tuner.design(math.exp(x), r)
    if best is not None and best.ctl.ki >= found.ctl.ki:
        return best
    inside, outside = math.log(cands[k]), x   # kept / not kept (or no better)
    d = found
    for _ in range(30):
        mid = 0.5 * (inside + outside)
        dm, _msg = tuner.design(math.exp(mid), r)
        if dm is not None and dm.ctl.ki >= d.ctl.ki:
            inside, d = mid, dm
        else:
            outside = mid
    return d


def _for_bandwidth(tuner: _Tuner, ratios, target, targets):
    """For each ratio, the crossover whose closed loop has the target bandwidth; then the checks."""
    def excess(s, r):
        got, _ = tuner.gains(math.exp(s), r)
        return math.nan if got is None else tuner.bandwidth(got[0]) - target

    best, why = None, "no design reaches it"
    for r in ratios:
        lg = np.log(tuner.candidates)
        f = np.array([excess(s, r) for s in lg])
        hit = np.flatnonzero(np.isfinite(f[:-1]) & np.isfinite(f[1:]) & (f[:-1] <= 0) & (f[1:] > 0))
        if not len(hit):
            continue
        x = brentq(excess, lg[hit[0]], lg[hit[0] + 1], args=(r,), xtol=1e-12)
        d, msg = tuner.design(math.exp(x), r)
        if d is not None and (best is None or d.gm > best.gm):
            best = d
        why = msg or why
    if best is None:
        raise DesignError(f"bandwidth {target:.4g} rad/s with {targets}: {why}")
    return best
