"""A written specification of limits, and the check of a study against it.

A specification is TOML (or its parsed dict)::

    name = "positioning axis, acceptance"      # optional
    description = "..."                         # optional

    allowed_verdicts = ["not_settled"]        # optional, default none: every failure counts

    [limits]
    max_overshoot_percent = 10.0
    max_abs_offset_m = 1e-4
    max_settling_time_s = 1.5
    min_phase_margin_deg = 30.0

Every run's verdict (:func:`tlw.design.verdict.judge`, the ``status`` and ``verdict_passed``
columns of the runs table) is part of the specification: a run that did not pass fails with
``"verdict <kind>"`` (kind: diverged, end_stop, limit_cycle, not_settled, or command_chatter for
a run that settled with a chattering command), unless ``allowed_verdicts`` names that kind
(:data:`tlw.report.verdicts.FAILURE_KINDS`). A controller with any such failed run fails.
Run limits (:data:`RUN_LIMITS`) apply to every (controller, scenario) row of the runs table;
margin limits (:data:`MARGIN_LIMITS`) apply once per controller, to its nominal loop's margins,
and count against every row of that controller. A diverged run fails (``"diverged"``), and so
does a NaN metric under a limit (never settled, never rose: the metric is not met). A
controller without margins (no linear law) is not checked against the margin limits; the
summary says ``"n/a"``. An unknown key is an error naming the key.

>>> spec = Specification.from_toml({"limits": {"max_overshoot_percent": 10}})
>>> dict(spec.limits)
{'max_overshoot_percent': 10.0}
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from tlw.plant.errors import TlwError
from tlw.plant.frozen_mapping import FrozenMapping
from tlw.plant.limits import read_toml
from .verdicts import FAILURE_KINDS, STATUSES, failure_kind, verdict_counts

__all__ = ["SpecError", "RUN_LIMITS", "MARGIN_LIMITS", "Specification", "SpecResult"]

#: run limit -> (runs column, "max" | "min", unit)
RUN_LIMITS = FrozenMapping({
    "max_abs_offset_m": ("abs_offset_m", "max", "m"),
    "max_overshoot_percent": ("overshoot_percent", "max", "%"),
    "max_rise_time_s": ("rise_time_s", "max", "s"),
    "max_settling_time_s": ("settling_time_s", "max", "s"),
    "max_iae_m_s": ("iae_m_s", "max", "m s"),
    "max_itae_m_s2": ("itae_m_s2", "max", "m s^2"),
    "max_control_energy_V2_s": ("control_energy_V2_s", "max", "V^2 s"),
    "max_saturation_time_s": ("saturation_time_s", "max", "s"),
})
#: margin limit -> (margins key, "max" | "min", unit)
MARGIN_LIMITS = FrozenMapping({
    "min_phase_margin_deg": ("phase_margin_deg", "min", "deg"),
    "min_gain_margin_dB": ("gain_margin_dB", "min", "dB"),
    "min_delay_margin_s": ("delay_margin_s", "min", "s"),
    "max_peak_sensitivity": ("peak_sensitivity", "max", ""),
})
_TOP_KEYS = ("name", "description", "limits", "allowed_verdicts")


class SpecError(TlwError, ValueError):
    """A specification that cannot be used; the message names the key."""


def _violates(value, bound: float, sense: str) -> bool:
    if value is None:
        return True
    value = float(value)
    if math.isnan(value):
        return True
    return value > bound if sense == "max" else value < bound


def _fmt(value, bound: float, sense: str, unit: str) -> str:
    op = ">" if sense == "max" else "<"
    shown = "NaN" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{float(value):.4g}"
    return f"{shown} {op} {bound:.4g}{(' ' + unit) if unit else ''}"


@dataclass(frozen=True, eq=False)
class Specification:
    """Limits on the runs and on the nominal margins (see the module docstring).

    Attributes
    ----------
    limits : mapping name -> bound
        Names of :data:`RUN_LIMITS` and :data:`MARGIN_LIMITS` (units in the names).
    name, description : str
    allowed_verdicts : tuple of str
        Failure kinds of :data:`tlw.report.verdicts.FAILURE_KINDS` that do not fail a run
        (default none).
    """

    limits: Mapping[str, float]
    name: str = "specification"
    description: str = ""
    allowed_verdicts: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.limits, Mapping) or not self.limits:
            raise SpecError("limits: expected a [limits] table with at least one limit")
        out = {}
        for key, value in self.limits.items():
            if key not in RUN_LIMITS and key not in MARGIN_LIMITS:
                raise SpecError(f"limits: unknown key {key!r}; expected some of "
                                f"{[*RUN_LIMITS, *MARGIN_LIMITS]}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SpecError(f"limits.{key}: expected a finite number, got {value!r}")
            out[key] = float(value)
        object.__setattr__(self, "limits", FrozenMapping(out))
        for key in ("name", "description"):
            if not isinstance(getattr(self, key), str):
                raise SpecError(f"{key}: expected a string, got {getattr(self, key)!r}")
        allowed = self.allowed_verdicts
        if isinstance(allowed, str) or not all(isinstance(a, str) for a in allowed):
            raise SpecError(f"allowed_verdicts: expected a list of failure kinds, got {allowed!r}")
        bad = [a for a in allowed if a not in FAILURE_KINDS]
        if bad:
            raise SpecError(f"allowed_verdicts: unknown failure kind {bad[0]!r}; expected some "
                            f"of {list(FAILURE_KINDS)}")
        object.__setattr__(self, "allowed_verdicts", tuple(dict.fromkeys(allowed)))

    @classmethod
    def from_toml(cls, source: str | Path | Mapping[str, Any]) -> "Specification":
        """From ``source``, a TOML file or its parsed dict; SpecError naming a bad or unknown
        key."""
        if isinstance(source, Mapping):
            data = source
        else:
            data = read_toml(source, what="specification", error=SpecError)
        for key in data:
            if key not in _TOP_KEYS:
                raise SpecError(f"specification: unknown key {key!r}; expected some of {list(_TOP_KEYS)}")
        if "limits" not in data:
            raise SpecError("specification: expected a [limits] table")
        if not isinstance(data["limits"], Mapping):
            raise SpecError(f"limits: expected a table, got {data['limits']!r}")
        allowed = data.get("allowed_verdicts", ())
        return cls(dict(data["limits"]), data.get("name", "specification"), data.get("description", ""),
                   tuple(allowed) if isinstance(allowed, (list, tuple)) else allowed)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "description": self.description, "limits": dict(self.limits),
                "allowed_verdicts": list(self.allowed_verdicts)}

    def check(self, study) -> "SpecResult":
        """Each row of ``study.runs`` and each controller's margins against the limits.

        ``study``: a :class:`tlw.report.study.StudyResult`, or anything with ``runs`` (a
        DataFrame with ``controller``, ``scenario_id`` and the limited columns) and
        ``margins`` (controller -> dict or None).
        """
        runs = study.runs
        margins = dict(getattr(study, "margins", {}) or {})
        run_limits = {k: v for k, v in self.limits.items() if k in RUN_LIMITS}
        margin_limits = {k: v for k, v in self.limits.items() if k in MARGIN_LIMITS}
        for key in run_limits:
            column = RUN_LIMITS[key][0]
            if column not in runs:
                raise SpecError(f"limits.{key}: the runs table has no column {column!r}")
        controllers = list(dict.fromkeys(runs["controller"].astype(str)))
        margin_fail: dict[str, list[str]] = {}
        margin_status: dict[str, str] = {}
        for c in controllers:
            m = margins.get(c)
            if not margin_limits:
                margin_status[c] = "none"
                margin_fail[c] = []
            elif m is None or "error" in m:
                margin_status[c] = "n/a"
                margin_fail[c] = []
            else:
                fails = []
                for key, bound in margin_limits.items():
                    mk, sense, unit = MARGIN_LIMITS[key]
                    if _violates(m.get(mk), bound, sense):
                        fails.append(f"{key} ({_fmt(m.get(mk), bound, sense, unit)})")
                margin_fail[c] = fails
                margin_status[c] = "fail" if fails else "pass"
        rows = []
        judged = "status" in runs and "verdict_passed" in runs
        for rec in runs.to_dict(orient="records"):
            c = str(rec["controller"])
            if judged:
                kind = failure_kind(str(rec["status"]), bool(rec["verdict_passed"]))
                fails = [f"verdict {kind}"] if kind and kind not in self.allowed_verdicts else []
                # a diverged run has no metrics to check (unless divergence is allowed)
                skip_limits = kind == "diverged" and bool(fails)
            else:
                fails = ["diverged"] if bool(rec.get("diverged", False)) else []
                skip_limits = bool(fails)
            if not skip_limits:
                for key, bound in run_limits.items():
                    col, sense, unit = RUN_LIMITS[key]
                    if _violates(rec[col], bound, sense):
                        fails.append(f"{key} ({_fmt(rec[col], bound, sense, unit)})")
            fails += margin_fail.get(c, [])
            rows.append({"controller": c, "scenario_id": str(rec["scenario_id"]),
                         "kind": rec.get("kind"), "status": rec.get("status") if judged else None,
                         "passed": not fails, "failed_limits": "; ".join(fails),
                         "verdict_failures": (rec.get("verdict_failures") or "") if judged else ""})
        table = pd.DataFrame(rows, columns=["controller", "scenario_id", "kind", "status", "passed",
                                            "failed_limits", "verdict_failures"])
        counts = verdict_counts(runs).set_index("controller") if judged else None
        summary = []
        for c in controllers:
            sub = table[table["controller"] == c]
            names = sorted({f.split(" (")[0] for cell in sub["failed_limits"] if cell
                            for f in cell.split("; ")})
            row = {"controller": c, "n_runs": len(sub), "n_failed": int((~sub["passed"]).sum()),
                   "passed": bool(sub["passed"].all()), "margins": margin_status[c],
                   "failed_limits": ", ".join(names),
                   "failed_scenarios": ", ".join(sub.loc[~sub["passed"], "scenario_id"])}
            for k in (*STATUSES, "command_chatter"):
                row[k] = int(counts.loc[c, k]) if counts is not None and c in counts.index else None
            summary.append(row)
        by_controller = pd.DataFrame(summary, columns=["controller", "n_runs", "n_failed", "passed",
                                                       "margins", "failed_limits", *STATUSES,
                                                       "command_chatter", "failed_scenarios"])
        return SpecResult(self, bool(table["passed"].all()) if len(table) else True, table,
                          by_controller)


@dataclass(frozen=True, eq=False)
class SpecResult:
    """The check of a study against a :class:`Specification`.

    Attributes
    ----------
    spec : Specification
    passed : bool
        Every row passed (True for an empty table).
    table : DataFrame
        One row per (controller, scenario): ``status`` (the verdict, None without verdicts),
        ``passed``, ``failed_limits`` (``"verdict <kind>"`` for a failed verdict not allowed,
        then each failing limit with value and bound, ``"; "``-separated; ``"diverged"`` for a
        diverged run) and the verdict's own ``verdict_failures``.
    by_controller : DataFrame
        Per controller: ``n_runs``, ``n_failed``, ``passed``, ``margins`` ("pass", "fail",
        "n/a" without a linear loop, "none" without margin limits), the names of the failing
        limits (``verdict <kind>`` for failed verdicts), the count of runs per verdict status
        and of settled runs with command chatter (None without verdicts), and the ids of
        every failed scenario.
    """

    spec: Specification
    passed: bool
    table: pd.DataFrame
    by_controller: pd.DataFrame = field(default_factory=pd.DataFrame)

    def summary(self) -> str:
        """A few lines: overall verdict, then one line per controller."""
        lines = [f"{self.spec.name}: {'PASS' if self.passed else 'FAIL'}"]
        for rec in self.by_controller.to_dict(orient="records"):
            verdict = "pass" if rec["passed"] else f"FAIL {rec['n_failed']}/{rec['n_runs']}"
            extra = f" ({rec['failed_limits']})" if rec["failed_limits"] else ""
            lines.append(f"  {rec['controller']}: {verdict}{extra}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"spec": self.spec.to_dict(), "passed": self.passed,
                "by_controller": self.by_controller.to_dict(orient="records"),
                "table": self.table.to_dict(orient="records")}
