"""The loop margins of a state-feedback law and the catalogue's margin-tuned designs.

:func:`loop_stability_margins` reads the gain, phase and disk margins of a loop broken at the
plant input off a dense frequency grid; :func:`design_margins` gives them for a
:class:`~tlw.design.statefb.StateFeedback` with its Kalman filter in the loop, on the design
model (or its physical plant with the moving mass scaled); :func:`margin_tuned` takes the
fastest member of a one-scalar family of designs (Bessel bandwidth, or the LQR's command
weight) whose own loop keeps the plant verification's margins with a reserve at the design
point and with the load mass halved and doubled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from tlw.design.base import DesignError
from tlw.design.plant_model import DesignModel
from tlw.design.statefb import (BRYSON, StateFeedback, bryson_weights, default_measured, default_poles,
                                is_physical_model, output_rate_weight)

__all__ = ["MARGIN_RESERVE", "MARGIN_TARGETS", "LOAD_MASS_FACTORS", "PLACE_BANDWIDTHS_RAD_S",
           "LQR_COMMAND_SCALES_V", "LoopMargins", "loop_stability_margins", "design_margins",
           "held_piston_radius", "margin_tuned"]

#: What :func:`margin_tuned` asks of its loop at the design point: the plant verification's
#: targets 6 dB / 30 deg / disk 0.4 (``tlw.design.verification.MarginTargets``) with half as
#: much again in reserve for what the design model does not see.
MARGIN_RESERVE = {"gain_margin_dB": 9.0, "phase_margin_deg": 45.0, "disk_margin": 0.6}
#: What it asks with the moving mass halved and doubled: the verification's targets with a
#: tenth in reserve for the strokes and valve directions the check leaves out (measured: the
#: retracting point's gain margin is ~5 dB below the design point's).
MARGIN_TARGETS = {"gain_margin_dB": 6.6, "phase_margin_deg": 33.0, "disk_margin": 0.44}
#: Load-mass factors of the robustness check (the 0.5x-2x range of the mass sweep).
LOAD_MASS_FACTORS = (0.5, 2.0)
#: Bessel bandwidths [rad/s] of the feedback poles :func:`margin_tuned` tries, fastest first;
#: the top keeps the closed loop a decade below the 1 kHz stand's Nyquist frequency.
PLACE_BANDWIDTHS_RAD_S = tuple(float(w) for w in np.geomspace(120.0, 10.0, 19))
#: Bryson's largest command [V] (R = 1 / u^2) :func:`margin_tuned` tries, fastest first: from
#: the valve's full 10 V range down to a hundredth of it.
LQR_COMMAND_SCALES_V = tuple(float(u) for u in np.geomspace(10.0, 0.1, 9))


@dataclass(frozen=True)
class LoopMargins:
    """Margins of a loop L broken at the plant input: the smallest |gain margin| over every
    phase crossover [dB], the smallest |phase margin| over every gain crossover [deg], the
    balanced disk margin alpha, and whether 1 + L has its zeros inside the unit circle:
    ``gain_margin_dB``, ``phase_margin_deg``, ``disk_margin`` and ``stable``."""

    gain_margin_dB: float
    phase_margin_deg: float
    disk_margin: float
    stable: bool

    def meets(self, targets: dict[str, float]) -> bool:
        """Stable and every margin at least its target in ``targets`` (keys as
        :data:`MARGIN_RESERVE`)."""
        return bool(self.stable and abs(self.gain_margin_dB) >= targets["gain_margin_dB"]
                    and abs(self.phase_margin_deg) >= targets["phase_margin_deg"]
                    and self.disk_margin >= targets["disk_margin"])

    def shortfall(self, targets: dict[str, float]) -> float:
        """The worst margin as a fraction of its target in ``targets`` (>= 1: all met; -inf if
        unstable)."""
        if not self.stable:
            return -math.inf
        return min(abs(self.gain_margin_dB) / targets["gain_margin_dB"],
                   abs(self.phase_margin_deg) / targets["phase_margin_deg"],
                   self.disk_margin / targets["disk_margin"])

    def to_dict(self) -> dict[str, Any]:
        return {"gain_margin_dB": float(self.gain_margin_dB),
                "phase_margin_deg": float(self.phase_margin_deg),
                "disk_margin": float(self.disk_margin), "stable": bool(self.stable)}


def _ss_response(sys: control.StateSpace, w: np.ndarray) -> np.ndarray:
    """SISO discrete response C (zI - A)^-1 B + D at z = exp(j w Ts), one batched solve."""
    a, b, c, d = (np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D))
    z = np.exp(1j * np.asarray(w, float) * float(sys.dt))
    m = z[:, None, None] * np.eye(a.shape[0]) - a
    x = np.linalg.solve(m, np.broadcast_to(b.astype(complex), (z.size, *b.shape)))
    return (c @ x)[:, 0, 0] + d[0, 0]


def _loop_grid(loop: control.StateSpace, n_per_decade: int) -> np.ndarray:
    """Log grid [rad/s] from 1e-2 rad/s to Nyquist, denser across lightly damped loop poles."""
    ts = float(loop.dt)
    hi = math.pi / ts
    grid = [np.geomspace(1e-2, hi, int(n_per_decade * math.log10(hi / 1e-2)))]
    poles = np.asarray(loop.poles(), complex)
    for p in np.log(poles[np.abs(poles) > 1e-300]) / ts:
        wn = abs(p)
        if 0 < wn < hi and -p.real / wn < 0.3:
            grid.append(wn * (1.0 + max(-p.real / wn, 1e-4) * np.linspace(-8.0, 8.0, 81)))
    w = np.unique(np.concatenate(grid))
    return w[(w > 0) & (w <= hi)]


def _crossing(fun, lo: float, hi: float, n: int = 40) -> float:
    """Bisection for the sign change of fun between lo and hi [rad/s] (geometric midpoints)."""
    f_lo = fun(np.array([lo]))[0]
    for _ in range(n):
        mid = math.sqrt(lo * hi)
        f_mid = fun(np.array([mid]))[0]
        if (f_mid > 0) == (f_lo > 0):
            lo, f_lo = mid, f_mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


def loop_stability_margins(loop: control.StateSpace, n_per_decade: int = 400) -> LoopMargins:
    """Margins of a discrete SISO loop L (negative feedback) from its response on a dense grid
    (:func:`_loop_grid`), every crossing refined by bisection: the smallest |gain margin| over
    the phase crossovers (Im L = 0, Re L < 0; the Nyquist frequency included) [dB], the
    smallest |phase margin| over the gain crossovers (|L| = 1) [deg], and the balanced disk
    margin alpha = 1 / max |S - 1/2|, S = 1 / (1 + L) (Seiler, Packard & Gahinet, "An
    introduction to disk margins", IEEE Control Systems Magazine 40(5), 2020). The same
    figures as :func:`tlw.design.metrics.loop_margins` and the plant verification's disk
    margin, at a tenth of their cost, for a design search that evaluates many loops. The grid
    has ``n_per_decade`` points per decade."""
    w = _loop_grid(loop, n_per_decade)

    def resp(ws):
        return _ss_response(loop, ws)

    lw = resp(w)
    gms, pms = [], []
    mag = np.abs(lw) - 1.0
    for k in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        wc = _crossing(lambda x: np.abs(resp(x)) - 1.0, w[k], w[k + 1])
        pms.append(math.degrees(np.angle(-resp(np.array([wc]))[0])))
    im = lw.imag
    for k in np.nonzero((np.sign(im[:-1]) * np.sign(im[1:]) < 0) & (lw.real[:-1] + lw.real[1:] < 0))[0]:
        wp = _crossing(lambda x: resp(x).imag, w[k], w[k + 1])
        gms.append(-20.0 * math.log10(abs(resp(np.array([wp]))[0])))
    if lw[-1].real < 0 and abs(lw[-1].imag) <= 1e-9 * abs(lw[-1]):    # L is real at Nyquist
        gms.append(-20.0 * math.log10(abs(lw[-1])))
    dist = np.abs(1.0 / (1.0 + lw) - 0.5)
    i = int(np.argmax(dist))
    fine = np.linspace(w[max(i - 1, 0)], w[min(i + 1, w.size - 1)], 81)
    alpha = 1.0 / max(dist[i], np.abs(1.0 / (1.0 + resp(fine)) - 0.5).max())
    d = 1.0 + float(np.asarray(loop.D)[0, 0])           # u = -y: A - B C / (1 + D)
    a_cl = np.asarray(loop.A) - np.asarray(loop.B) @ np.asarray(loop.C) / d
    stable = bool(np.all(np.abs(np.linalg.eigvals(a_cl)) < 1.0))
    gm = min(gms, key=abs) if gms else math.inf
    pm = min(pms, key=abs) if pms else math.inf
    return LoopMargins(float(gm), float(pm), float(alpha), stable)


def _law_loop(controller: StateFeedback, plant_c) -> control.StateSpace:
    """L = -law G for a continuous plant (outputs stroke, p1, p2) discretised with a ZOH."""
    dm = controller.design_model
    g = control.c2d(plant_c, dm.sample_time_s, "zoh")
    law = controller.measurement_law()[:, 1:]          # stroke, p1, p2 -> command
    return -control.series(g, law)                     # the law is u = law(y): L = -law G


def _physical_plant(dm: DesignModel, *, mass_factor: float = 1.0,
                    damping_per_s: float = 0.0) -> control.StateSpace:
    """The continuous design model with outputs (stroke, p1, p2), its moving mass scaled by
    ``mass_factor`` (the rate row over the factor) and ``damping_per_s`` [1/s] added to the
    rate's damping."""
    if not is_physical_model(dm) or dm.sys_c is None:
        raise DesignError(f"expected a model with the plant's states (stroke, rate, p1, p2), got "
                          f"{dm.source}")
    a = np.array(dm.sys_c.A, float)
    a[1] /= mass_factor
    a[1, 1] -= damping_per_s
    n = a.shape[0]
    c = np.vstack([np.asarray(dm.sys_c.C, float)[:1], np.eye(n)[2:4]])
    return control.ss(a, np.asarray(dm.sys_c.B, float), c, np.zeros((3, 1)))


def design_margins(controller: StateFeedback, mass_factor: float = 1.0) -> LoopMargins:
    """The margins of the controller's own loop on its design model, the Kalman filter in
    the loop (:meth:`StateFeedback.loop_transfer`): the loop-transfer-recovery check, since
    the observer gives away margin the state feedback alone has (Doyle 1978). With
    ``mass_factor`` != 1 the loop is closed around the model with its moving mass scaled
    (a model with the plant's states only), the controller unchanged."""
    if not (math.isfinite(mass_factor) and mass_factor > 0):
        raise DesignError(f"mass_factor: expected a positive factor, got {mass_factor}")
    if mass_factor == 1.0:
        loop = controller.loop_transfer()
    else:
        loop = _law_loop(controller, _physical_plant(controller.design_model, mass_factor=mass_factor))
    return loop_stability_margins(loop)


def held_piston_radius(controller: StateFeedback, damping_per_s: float) -> float:
    """Spectral radius of the controller's linear law around its design model with the
    piston's rate damped by ``damping_per_s`` [1/s] more (friction's slope at rest per unit
    mass; large values hold the piston), discretised with a zero-order hold. Below 1: the
    loop stays stable with the piston held. Only for a model with the plant's states and the
    linear Kalman observer."""
    if controller.observer != "kalman":
        raise DesignError("held_piston_radius: expected the linear Kalman observer, got 'ukf'")
    if not (math.isfinite(damping_per_s) and damping_per_s >= 0):
        raise DesignError(f"damping_per_s: expected a damping >= 0 [1/s], got {damping_per_s}")
    loop = _law_loop(controller, _physical_plant(controller.design_model, damping_per_s=damping_per_s))
    a_cl = np.asarray(loop.A) - np.asarray(loop.B) @ np.asarray(loop.C)
    return float(np.abs(np.linalg.eigvals(a_cl)).max())


def _check_targets(name: str, targets: dict[str, float] | None, default: dict[str, float]) -> dict:
    t = dict(default if targets is None else targets)
    if set(t) != set(default) or not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0
                                         for v in t.values()):
        raise DesignError(f"{name}: expected finite values >= 0 for {sorted(default)}, got {targets}")
    return t


def margin_tuned(design_model: DesignModel, method: str = "place", *,
                 measured: tuple[str, ...] | None = None, reserve: dict[str, float] | None = None,
                 targets: dict[str, float] | None = None, **settings) -> StateFeedback:
    """The fastest member of a one-scalar family of designs whose own loops keep the margins.

    Families: ``method="place"``, :func:`default_poles` at each bandwidth of
    :data:`PLACE_BANDWIDTHS_RAD_S`; ``"lqr"``, :func:`bryson_weights` (plus
    :func:`output_rate_weight` for a model without the plant's states) with the largest command
    of :data:`LQR_COMMAND_SCALES_V` (R = 1 / u^2: a larger u is faster). Tried fastest first,
    the first member is returned whose :func:`design_margins` (the Kalman filter in the loop)
    meet ``reserve`` (default :data:`MARGIN_RESERVE`) on the design model and, for a model with
    the plant's states, ``targets`` (default :data:`MARGIN_TARGETS`) with the moving mass
    scaled by each of :data:`LOAD_MASS_FACTORS`; if none does, the one nearest to them (the
    largest worst ratio of margin to target, :meth:`LoopMargins.shortfall`).

    Parameters
    ----------
    design_model : DesignModel
    method : {"place", "lqr"}
    measured : ("stroke_m",) or MEASURED, optional
        Default :func:`default_measured` (the pressures too when the model has the plant's states).
    reserve, targets : dict, optional
        Margins as :data:`MARGIN_RESERVE`: ``gain_margin_dB`` [dB], ``phase_margin_deg``
        [deg], ``disk_margin``.
    **settings
        Other :class:`StateFeedback` settings (not ``method``, ``poles``, ``Q``, ``R``).

    Returns
    -------
    StateFeedback
        With ``tuning_``: the scalar's name and value, the margins at each mass factor, and
        whether they meet their targets (also in :meth:`StateFeedback.describe`).
    """
    reserve = _check_targets("reserve", reserve, MARGIN_RESERVE)
    targets = _check_targets("targets", targets, MARGIN_TARGETS)
    for key in ("poles", "Q", "R", "method"):
        if key in settings:
            raise DesignError(f"{key}: set by margin_tuned's search; expected it not given")
    measured = default_measured(design_model) if measured is None else tuple(measured)
    if method == "place":
        scalar, values = "bandwidth_rad_per_s", PLACE_BANDWIDTHS_RAD_S

        def build(v):
            return StateFeedback(design_model, method="place", poles=default_poles(design_model, v),
                                 measured=measured, **settings)
    elif method == "lqr":
        scalar, values = "command_scale_V", LQR_COMMAND_SCALES_V
        q, r = bryson_weights(design_model)
        q = q + output_rate_weight(design_model)

        def build(v):
            return StateFeedback(design_model, method="lqr", Q=q, R=r * (BRYSON["command_V"] / v) ** 2,
                                 measured=measured, **settings)
    else:
        raise DesignError(f"method: expected one of ['lqr', 'place'], got {method!r}")
    factors = LOAD_MASS_FACTORS if is_physical_model(design_model) and design_model.sys_c is not None else ()
    cases = [(1.0, reserve)] + [(f, targets) for f in factors]
    best = None
    for v in values:
        ctrl = build(v)
        margins = {f: design_margins(ctrl, f) for f, _ in cases}
        score = min(margins[f].shortfall(t) for f, t in cases)
        if best is None or score > best[2]:
            best = (ctrl, v, score, margins)
        if score >= 1.0:
            break
    ctrl, v, score, margins = best
    ctrl.tuning_ = {"scalar": scalar, "value": float(v), "met": bool(score >= 1.0),
                    "reserve": reserve, "targets": targets,
                    "margins": [{"mass_factor": float(f), **m.to_dict()} for f, m in margins.items()]}
    return ctrl
