"""A design from an identified model, checked against the model's own uncertainty: the loop
margins of the designed law over draws of the identified parameters from their covariance.

The law stays as designed (from the nominal model); each draw replaces the plant by the model
with drawn parameters (:mod:`tlw.identify.model_draws`), sampled as the design model was
(:func:`tlw.design.plant_model.design_model_from_linear`). Reported: the quantiles of the gain,
phase and disk margins over the draws, the fraction of draws whose loop is unstable or misses
a target (:class:`~tlw.design.verification.MarginTargets`), and a flag when that fraction is
above :data:`FLAG_FRACTION` (5 %): the data do not pin the plant down well enough for this
design's margins to be trusted.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import control
import numpy as np

from tlw.identify.model_draws import parameter_draws, system_from_parameters
from tlw.identify.models import LinearModel

from .base import Controller, DesignError
from .metrics import loop_margins
from .plant_model import DesignModel, design_model_from_linear
from .verification import (MarginTargets, analysis_open_loop, disk_margin, frequency_grid,
                           reachable_feedback)

__all__ = ["FLAG_FRACTION", "DRAWS", "RobustMargins", "margins_over_draws"]

#: A design is flagged when more than this fraction of the draws misses a target.
FLAG_FRACTION = 0.05
#: Draws of the identified parameters (the standard error of a 5 % fraction at 100 draws: 2.2 %).
DRAWS = 100


@dataclass(frozen=True)
class RobustMargins:
    """Margins of one law over draws of the identified model.

    Attributes
    ----------
    n_draws : int
        Draws evaluated.
    quantiles : dict
        ``{"gain_margin_dB" | "phase_margin_deg" | "disk_margin": {"p5", "p50", "p95"}}``
        over the stable draws.
    unstable_fraction : float
        Draws whose closed loop is unstable.
    below_target_fraction : float
        Draws unstable or below any target.
    targets : MarginTargets
        The targets.
    seed : int
        Seed of the draws.
    unresampled_fraction : float
        Draws of a discrete model that have no continuous equivalent to resample to the
        controller's rate (counted below the targets).
    """

    n_draws: int
    quantiles: dict
    unstable_fraction: float
    below_target_fraction: float
    targets: MarginTargets = field(default_factory=MarginTargets)
    seed: int = 0
    unresampled_fraction: float = 0.0

    @property
    def flagged(self) -> bool:
        """True when more than :data:`FLAG_FRACTION` of the draws miss a target."""
        return self.below_target_fraction > FLAG_FRACTION

    def summary(self) -> str:
        q = self.quantiles
        parts = [f"{k.split('_')[0] if k != 'disk_margin' else 'disk'} "
                 f"{v['p5']:.3g} / {v['p50']:.3g}" for k, v in q.items() if v]
        verdict = "FLAGGED" if self.flagged else "ok"
        return (f"over {self.n_draws} draws of the identified parameters: 5th percentile / median "
                f"{', '.join(parts)}; {100 * self.below_target_fraction:.1f} % of draws below the "
                f"targets ({100 * self.unstable_fraction:.1f} % unstable): {verdict}")

    def to_dict(self) -> dict:
        return {"n_draws": self.n_draws, "seed": self.seed, "quantiles": self.quantiles,
                "unstable_fraction": self.unstable_fraction,
                "below_target_fraction": self.below_target_fraction,
                "unresampled_fraction": self.unresampled_fraction, "flagged": self.flagged,
                "flag_fraction": FLAG_FRACTION, "targets": self.targets.to_dict()}


def _stroke_law(controller: Controller, dm: DesignModel) -> control.StateSpace:
    law = controller.measurement_law()
    if law is None:
        raise DesignError(f"{type(controller).__name__}: no linear law to check over draws")
    if np.any(np.asarray(law.B)[:, 2:]) or np.any(np.asarray(law.D)[:, 2:]):
        raise DesignError("margins over draws: the law measures pressures, which an identified "
                          "stroke model does not have")
    if not np.isclose(float(law.dt), dm.sample_time_s, rtol=1e-9):
        raise DesignError("margins over draws: the law's sample time is not the design model's")
    return law[:, 1]


def margins_over_draws(controller: Controller, model: LinearModel, dm: DesignModel, *,
                       n_draws: int = DRAWS, seed: int = 0,
                       targets: MarginTargets = MarginTargets()) -> RobustMargins:
    """The loop margins of ``controller`` (designed on ``dm``, the design model of ``model``)
    over ``n_draws`` draws of ``model``'s parameters.

    Parameters
    ----------
    controller : Controller
        With a linear, stroke-only law (``measurement_law()``).
    model : LinearModel
        The identified model ``dm`` was made from, with its covariance.
    dm : DesignModel
        The design model (its parameters and sample time are used for every draw).
    n_draws : int
        Number of draws.
    seed : int
        Seed of the draws.
    targets : MarginTargets
        What each draw's loop must meet.
    """
    k_y = reachable_feedback(controller.measurement_law()) if _stroke_law(controller, dm) else None
    draws = parameter_draws(model, n_draws, seed)
    values = {"gain_margin_dB": [], "phase_margin_deg": [], "disk_margin": []}
    unstable = below = unsampled = 0
    for theta in draws:
        drawn = replace(model, sys=system_from_parameters(model, theta))
        try:
            plant = design_model_from_linear(drawn, dm.params, name="draw",
                                             sample_time_s=dm.sample_time_s).sys_d
        except DesignError:
            # A drawn discrete model with a real pole <= 0 has no continuous equivalent to
            # resample: a plant outside the family the design assumed, counted as a miss.
            unsampled += 1
            below += 1
            continue
        closed = control.feedback(plant, k_y, sign=1)
        if np.max(np.abs(closed.poles())) >= 1.0:
            unstable += 1
            below += 1
            continue
        loop = analysis_open_loop(plant, k_y)
        m = loop_margins(loop)
        gm, pm = abs(m.gain_margin_dB), abs(m.phase_margin_deg)
        alpha = disk_margin(loop, frequency_grid(loop, n_per_decade=40)).alpha
        for k, v in (("gain_margin_dB", gm), ("phase_margin_deg", pm), ("disk_margin", alpha)):
            values[k].append(v)
        if gm < targets.gain_margin_dB or pm < targets.phase_margin_deg or alpha < targets.disk_margin:
            below += 1
    quantiles = {k: ({f"p{q}": float(np.percentile(np.asarray(v)[np.isfinite(v)], q))
                      for q in (5, 50, 95)} if np.isfinite(v).any() else {})
                 for k, v in values.items()}
    n = len(draws)
    return RobustMargins(n, quantiles, unstable / n, below / n, targets, seed, unsampled / n)
