"""Linearisation of the nonlinear plant about an operating point, as python-control objects.

The operating point is a steady state at a frozen stroke (:func:`~tlw.plant.operating.steady_state`)
for a given parameter set (load mass, external load and supply pressure are parameters) and
valve command. The Jacobians of the compiled right-hand side are taken by central differences
with steps scaled to each state, then returned as ``control.StateSpace`` (states named) and the
transfer function from the valve command [V] to the stroke [m].

The valve's dead zone has no slope inside it, so a plant linearised at a centred valve has no
input gain. ``dead_zone="compensated"`` (default) gives the slope seen through an ideal inverse
dead zone, 1 / (u_max - u_dead) per volt, which is what a controller with dead-zone
compensation acts on; ``dead_zone="physical"`` gives the true slope (zero inside the zone).
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from .errors import ParameterError
from .frozen_systems import read_only_system
from .layout import N_STATES, STATE_NAMES, pack
from .model import rhs_opening
from .operating import OperatingPoint, steady_state
from .params import PlantParams

__all__ = ["LinearModel", "linearise", "tidy_polynomial"]

# Finite-difference steps per state: small against each state's range, large against the
# integrator-level noise of the right-hand side (the port-pressure iteration converges to
# ~1e-3 Pa).
_STEP = np.array([1e-6, 1e-6, 1e2, 1e2, 1e-6, 1e-4])
_OUTPUTS = {"stroke_m": 0, "stroke_rate_m_per_s": 1, "pressure_1_Pa": 2, "pressure_2_Pa": 3}


@dataclass(frozen=True)
class LinearModel:
    """A linearised plant: ``ss`` (all outputs requested), ``tf`` (command -> stroke) and the
    operating point. Inputs are deviations of the command [V], states and outputs deviations
    from the operating point in SI units.

    Attributes
    ----------
    ss : control.StateSpace
        The linearised plant, from the command deviation to all requested outputs.
    tf : control.TransferFunction
        Command deviation [V] -> stroke deviation [m].
    operating_point : OperatingPoint
        The steady state linearised about.
    state_names : tuple of str
        Names of the states of ``ss``.
    """

    ss: control.StateSpace
    tf: control.TransferFunction
    operating_point: OperatingPoint
    state_names: tuple[str, ...]

    def describe(self) -> str:
        """A readable summary: the operating point with units, the named signals, the
        transfer function command -> stroke and its poles with natural frequency and damping."""
        op = self.operating_point
        lines = [f"linearised at stroke {op.stroke_m:.4f} m, command {op.command_V:.4g} V: spool "
                 f"opening {op.spool_opening:.4g}, stroke rate {op.stroke_rate_m_per_s:.4g} m/s, "
                 f"p1 {op.pressure_1_Pa / 1e6:.4g} MPa, p2 {op.pressure_2_Pa / 1e6:.4g} MPa",
                 "deviations from the operating point, SI units; input command_V; states "
                 + ", ".join(self.state_names) + "; outputs " + ", ".join(self.ss.output_labels),
                 "transfer function command_V -> stroke_m:"]
        num, den = (np.asarray(c, float) for c in (self.tf.num[0][0], self.tf.den[0][0]))
        top, bottom = _polynomial_text(num), _polynomial_text(den)
        width = max(len(top), len(bottom))
        lines += ["  " + top.center(width), "  " + "-" * width, "  " + bottom.center(width),
                  "poles [rad/s]:"]
        for pole in sorted(self.ss.poles(), key=lambda z: (abs(z), z.imag)):
            if pole.imag < 0:
                continue
            wn = abs(pole)
            if pole.imag > 0:
                lines.append(f"  {pole.real:.4g} +- {pole.imag:.4g}j  (natural frequency {wn:.4g} "
                             f"rad/s, damping ratio {-pole.real / wn:.3g})")
            else:
                tau = f"time constant {1 / abs(pole.real):.4g} s" if pole.real else "integrator"
                lines.append(f"  {pole.real:.4g}  ({'unstable, ' if pole.real > 0 else ''}{tau})")
        return "\n".join(lines)

    def __post_init__(self) -> None:
        object.__setattr__(self, "ss", read_only_system(self.ss))
        object.__setattr__(self, "tf", read_only_system(self.tf))
        object.__setattr__(self, "state_names", tuple(self.state_names))


def _polynomial_text(c: np.ndarray) -> str:
    """``c[0] s^n + ... + c[n]`` with 4 significant digits."""
    n = len(c) - 1
    terms = []
    for k, v in enumerate(c):
        if v == 0:
            continue
        power = n - k
        mag = abs(v)
        coef = "" if (mag == 1 and power) else f"{mag:.4g}"
        var = "" if power == 0 else ("s" if power == 1 else f"s^{power}")
        body = f"{coef} {var}".strip() if coef and var else (coef or var)
        terms.append(("- " if v < 0 else "+ ") + body)
    text = " ".join(terms) or "0"
    return text[2:] if text.startswith("+ ") else "-" + text[2:]


def tidy_polynomial(c, w_lo: float, w_hi: float, rtol: float = 1e-8) -> np.ndarray:
    """Coefficients ``c`` (highest power first) of a polynomial in s with the round-off terms
    of a state-space to transfer-function conversion set to zero: a term ``c_k s^k`` whose size is below ``rtol``
    times the largest term's at both ends of the band ``[w_lo, w_hi]`` [rad/s] (the system's
    smallest and largest nonzero pole magnitudes; a monomial's share is monotonic in between)
    is dropped, and leading zeros go.

    >>> tidy_polynomial([-1.4e-14, -1.6e-12, 193.9, 1717.0], 3.9, 26.0).tolist()
    [193.9, 1717.0]
    """
    c = np.asarray(c, float).copy()
    powers = np.arange(len(c) - 1, -1, -1)
    negligible = np.ones(len(c), bool)
    for w in (w_lo, w_hi):
        size = np.abs(c) * float(w) ** powers
        negligible &= size < rtol * size.max()
    c[negligible] = 0.0
    nonzero = np.flatnonzero(c)
    return c[nonzero[0]:] if nonzero.size else np.zeros(1)


def _jacobian(y0, target, pv, n):
    a = np.empty((n, n))
    b = np.empty(n)
    dyp = np.empty(N_STATES)
    dym = np.empty(N_STATES)
    for j in range(n):
        h = _STEP[j]
        yp = y0.copy()
        ym = y0.copy()
        yp[j] += h
        ym[j] -= h
        rhs_opening(yp, target, pv, dyp)
        rhs_opening(ym, target, pv, dym)
        a[:, j] = (dyp[:n] - dym[:n]) / (2 * h)
    h = 1e-6
    rhs_opening(y0, target + h, pv, dyp)
    rhs_opening(y0, target - h, pv, dym)
    b[:] = (dyp[:n] - dym[:n]) / (2 * h)
    return a, b


def linearise(params: PlantParams, stroke_m: float, command_V: float = 0.0, *,
              outputs: tuple[str, ...] = ("stroke_m",), dead_zone: str = "compensated") -> LinearModel:
    """Linearise about the steady state at ``stroke_m`` [m] and ``command_V`` [V].

    Parameters
    ----------
    params : the parameter set
    stroke_m : stroke of the steady state [m]
    command_V : valve command of the steady state [V]
    outputs : names among stroke_m, stroke_rate_m_per_s, pressure_1_Pa, pressure_2_Pa
    dead_zone : "compensated" or "physical" (see the module docstring)
    """
    unknown = [o for o in outputs if o not in _OUTPUTS]
    if unknown or not outputs:
        raise ParameterError(f"outputs: unknown {unknown}; expected some of {list(_OUTPUTS)}")
    if dead_zone not in ("compensated", "physical"):
        raise ParameterError(f"dead_zone: expected 'compensated' or 'physical', got {dead_zone!r}")
    op = steady_state(params, stroke_m, command_V)
    pv = pack(params)
    spool = params.valve.spool_model
    # The spool is a state only with spool dynamics; its rate only with second order.
    n = {"none": 4, "first": 5, "second": 6}[spool]
    y0 = op.state()
    target = op.spool_opening
    a, b_opening = _jacobian(y0, target, pv, n)
    u_max, u_dead = params.valve.command_max_V, params.valve.dead_zone_V
    if dead_zone == "compensated" or abs(command_V) > u_dead:
        gain = 1.0 / (u_max - u_dead) if abs(command_V) < u_max else 0.0
    else:
        gain = 0.0
    if dead_zone == "physical" and abs(command_V) == u_dead:
        gain = 0.5 / (u_max - u_dead)   # one-sided slopes 0 and 1/(u_max - u_dead): the mean
    b = (b_opening * gain).reshape(n, 1)
    c = np.zeros((len(outputs), n))
    for i, name in enumerate(outputs):
        c[i, _OUTPUTS[name]] = 1.0
    d = np.zeros((len(outputs), 1))
    names = STATE_NAMES[:n]
    ss = control.ss(a, b, c, d, states=list(names), inputs=["command_V"], outputs=list(outputs),
                    name="plant_linearised")
    stroke_row = np.zeros((1, n))
    stroke_row[0, 0] = 1.0
    raw = control.ss2tf(control.ss(a, b, stroke_row, 0.0))
    mags = np.abs(np.linalg.eigvals(a))
    mags = mags[mags > 0]
    band = (mags.min(), mags.max()) if mags.size else (1.0, 1.0)
    tf = control.tf(tidy_polynomial(raw.num[0][0], *band), tidy_polynomial(raw.den[0][0], *band),
                    inputs=["command_V"], outputs=["stroke_m"])
    return LinearModel(ss=ss, tf=tf, operating_point=op, state_names=names)
