"""The naming rule of every key tlw writes (JSON files, ``--json`` output, MATLAB fields).

A key is a snake_case name without spaces. A number with a unit carries the unit as the
key's suffix, spelled one way: ``_m``, ``_s``, ``_V``, ``_Pa``, ``_N``, ``_kg``, ``_Hz``,
``_rad``, ``_deg``, ``_dB``, ``_percent``, and products and quotients of them written with
``_per_`` and exponents, e.g. ``_m_per_s2``, ``_rad_per_s``, ``_V_per_m_s`` (V/(m s)),
``_Pa_s_per_m3``, ``_V2_s``, ``_V_per_sample``. Counts, ratios, flags and figures without a unit carry none;
:data:`DIMENSIONLESS` names the ones that look as if they might.

>>> unitless_keys({"iae_m_s": 1e-3, "horizon": 20, "gain": 2.0, "kind": "pi",
...                "abs_offset_m": {"pi": 1e-6}, "sweep": [{"offset": 1.0}]})
['gain', 'sweep.offset']
"""

from __future__ import annotations

import re
from collections.abc import Mapping

__all__ = ["UNIT_SUFFIX", "DIMENSIONLESS", "COUNTS_BY_NAME", "has_unit", "unitless_keys"]

_BASE = r"(?:m|s|V|A|Pa|N|kg|Hz|rad|deg|dB|percent|W|J|bar|sample)\d?"
_PRODUCT = rf"{_BASE}(?:_{_BASE})*"
#: A key that ends in a unit: a product of base units, optionally ``_per_`` another product.
UNIT_SUFFIX = re.compile(rf"_(?:{_PRODUCT}(?:_per_{_PRODUCT})?|per_{_PRODUCT})$")

#: Numeric keys without a unit because their quantity has none: counts, ratios, fractions,
#: orders, weights of one kind and figures that are dimensionless by definition.
DIMENSIONLESS = frozenset({
    # counts, sizes and orders
    "na", "nb", "nk", "nx", "order", "horizon", "samples", "steps", "n_rows", "n_experiments",
    "n_sets", "grid_points", "variables", "constraints", "max_iter", "max_evaluations",
    "max_attempts", "starts", "decimate", "version", "hold_samples", "settling_samples",
    "stroke_lookahead_samples", "delay_margin_samples", "n_runs", "n_failed", "n_computed",
    "n_reused", "n_rejected", "n_draws", "n_montecarlo", "runs", "failed_runs", "fallbacks",
    "unconstrained", "seed", "iterations", "evaluations", "n_samples", "n_states",
    "n_starts", "nf", "fir_taps", "lines", "periods", "discard", "direction",
    # ratios, fractions, factors and normalised figures
    "setpoint_weight_b", "setpoint_weight_c", "derivative_filter_N", "integral_gain_scale",
    "command_fraction", "pressure_fraction", "forgetting", "resonance_damping", "damping",
    "mass_factor", "supply_factor", "friction_factor", "noise_scale", "saturated_fraction",
    "spectral_radius", "feedback_spectral_radius", "peak_sensitivity", "peak_complementary",
    "disk_margin", "gain_margin", "discharge_coefficient", "spool_damping_ratio",
    "spool_opening", "alpha", "ridge", "rtol", "relative_spread", "relative_std",
    "ti_td_ratio", "value", "fit", "residual_whiteness_p", "condition_number", "probability",
    "stuck_fraction",
    # counts of runs by verdict
    "settled", "not_settled", "limit_cycle", "end_stop", "diverged", "command_chatter",
})


#: Tables keyed by names (controllers, scenarios, verdicts) whose entries are counts or seeds.
COUNTS_BY_NAME = frozenset({"verdicts", "verdict_counts", "status_counts", "seeds", "scenarios",
                            "failed_runs_over_mass_sweep", "failed_runs"})


def has_unit(key: str) -> bool:
    """Whether ``key`` ends in a unit of the rule (``stroke_m``, ``omega3_rad_per_s``)."""
    return bool(UNIT_SUFFIX.search(key))


def unitless_keys(obj, path: str = "", *, named_by: str | None = None) -> list[str]:
    """The dotted paths of numeric entries of ``obj`` whose key has no unit and is not a
    known dimensionless name. A table keyed by names (``{"abs_offset_m": {"pi": 1e-6}}``)
    takes its unit from the key that holds it; list items are named by their list's key.

    Parameters
    ----------
    obj : mapping, list or value
        Decoded JSON.
    path : str, optional
        The dotted path of ``obj`` itself (for the paths returned).
    named_by : str or None, optional
        The key that holds ``obj``, if any.
    """
    found: list[str] = []
    if isinstance(obj, Mapping):
        for key, value in obj.items():
            key = str(key)
            where = f"{path}.{key}" if path else key
            named = named_by is not None and _is_named_table(named_by)
            if _is_number(value) and not (named or _has_meaning(key)):
                found.append(where)
            elif isinstance(value, (Mapping, list, tuple)):
                found.extend(unitless_keys(value, where, named_by=key))
    elif isinstance(obj, (list, tuple)):
        for value in obj:
            found.extend(p for p in unitless_keys(value, path, named_by=named_by)
                         if p not in found)
    return found


def _has_meaning(key: str) -> bool:
    return has_unit(key) or key in DIMENSIONLESS


def _is_named_table(parent: str) -> bool:
    return _has_meaning(parent) or parent in COUNTS_BY_NAME


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
