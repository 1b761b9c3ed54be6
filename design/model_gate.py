"""The gate an identified model passes before a controller is designed from it.

A design is only as good as its model, and the plant verification after the design catches a
bad model only once a controller exists. So the model itself is checked first; each check is
a reason to refuse it, in one line:

- **unstable poles**: a pole in the right half-plane (a discrete one outside the unit
  circle), unless it is an integrator: the axis integrates, so a pole within
  ``INTEGRATOR_BAND_RAD_PER_S`` of the origin is the integrator identified with its error;
- **a poor validation fit**: a free-run fit below ``MIN_FIT_PERCENT`` on the validation data
  (the fit of a sliding record is limited by the operating point's drift below the
  multisine's band, so the threshold is low; the resonance and gain checks of the identification are the sharper test);
- **a feedthrough**: a valve command cannot move the stroke within the same sample; a direct
  term D is an artefact of the estimator (``tlw identify --model ss --no-feedthrough``);
- **a resonance the data could not support**: the identification's own warning (no input
  power near the model's resonance).

Risks that do not refuse the model are warnings: a model whose data crossed the valve's dead
zone (a large-signal model, whose gain carries the dead zone's averaged loss), or data at an
end stop. ``accept_risk=True`` (``tlw design --accept-model-risk``) turns the refusals into
warnings that state the risk.
"""

from __future__ import annotations

import json
from pathlib import Path

import control
import numpy as np

from tlw.identify.models import LinearModel
from tlw.identify.summary import continuous_poles

from .base import DesignError

__all__ = ["check_model", "INTEGRATOR_BAND_RAD_PER_S", "MIN_FIT_PERCENT"]

INTEGRATOR_BAND_RAD_PER_S = 0.05
MIN_FIT_PERCENT = 20.0


def _fits(figures: dict) -> list[tuple[str, float]]:
    """(record, free-run fit %) of every validation entry, of a model or of its records."""
    entries = list(figures.get("validation", []))
    for record in figures.get("records", []):
        entries += record.get("validation", [])
    return [(e.get("experiment", "?"), float(e["fit_percent_simulation"][0])) for e in entries
            if e.get("fit_percent_simulation")]


def check_model(path: str | Path, model: LinearModel, *, accept_risk: bool = False) -> list[str]:
    """The model gate (see the module docstring) of ``model`` read from the model file
    ``path``. Returns the warnings; raises DesignError with the first reason to refuse the
    model unless ``accept_risk``."""
    figures = json.loads(Path(path).read_text()).get("figures") or {}
    name = Path(path).name
    refusals, warnings = [], []
    poles = continuous_poles(model.sys)
    unstable = [p for p in poles if p.real > 0 and abs(p) > INTEGRATOR_BAND_RAD_PER_S]
    if unstable:
        worst = max(unstable, key=lambda p: p.real)
        refusals.append(f"unstable pole at s = {worst.real:.4g}{worst.imag:+.4g}j rad/s (an integrator "
                        f"would lie within {INTEGRATOR_BAND_RAD_PER_S} rad/s of 0)")
    for record, fit in _fits(figures):
        if fit < MIN_FIT_PERCENT:
            refusals.append(f"validation fit {fit:.1f} % on {record}, below {MIN_FIT_PERCENT:g} %")
    d = np.asarray(control.ss(model.sys).D, float)
    if np.any(d != 0) and np.max(np.abs(d)) > 1e-9 * max(1.0, float(np.max(np.abs(control.ss(model.sys).C)))):
        refusals.append(f"a feedthrough D = {float(d.ravel()[0]):.3g} m/V: the stroke cannot follow the "
                        f"command within a sample (identify with --no-feedthrough)")
    for w in figures.get("warnings", []):
        if "cannot support" in w:
            refusals.append(w)
        elif "dead zone" in w or "end stop" in w or "stick-slip" in w:
            warnings.append(w)
    if refusals and not accept_risk:
        raise DesignError(f"{name}: model refused: {refusals[0]}"
                          + (f" (and {len(refusals) - 1} more)" if len(refusals) > 1 else "")
                          + "; --accept-model-risk designs from it anyway")
    warnings += [f"accepted at risk: {r}" for r in refusals]
    return [f"{name}: {w}" for w in warnings]
