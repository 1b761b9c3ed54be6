"""The verdicts of a study's runs: counted per controller, the failures listed, the worst runs.

Every run of a study carries the verdict of :func:`tlw.design.verdict.judge` on its trajectory
(columns ``status``, ``verdict_passed`` and ``verdict_failures`` of the runs table): settled,
limit_cycle, end_stop, diverged or not_settled, and passed (settled without command chatter
or end-stop contact). A run that did not pass is a *failure*; its *failure kind* is its status,
or ``"command_chatter"`` for a run that settled with a chattering command.

The **worst runs** of a controller are its runs sorted by, in order,

1. the severity of the status (:data:`SEVERITY`: diverged, end_stop, limit_cycle,
   not_settled, then settled),
2. failed before passed,
3. the IAE [m s] (larger first; a missing IAE first),
4. the overshoot [%] (larger first),

over every run of the study: nominal, corners, grid and Monte Carlo alike.

>>> import pandas as pd
>>> runs = pd.DataFrame({"controller": ["pi"] * 3, "scenario_id": ["nominal", "mc-000", "mc-001"],
...                      "kind": ["nominal", "montecarlo", "montecarlo"],
...                      "status": ["settled", "limit_cycle", "settled"],
...                      "verdict_passed": [True, False, True], "iae_m_s": [1e-3, 2e-3, 5e-3],
...                      "overshoot_percent": [1.0, 3.0, 2.0], "verdict_failures": ["", "limit cycle", ""]})
>>> worst_runs(runs, 2)
{'pi': ['mc-000', 'mc-001']}
>>> verdict_counts(runs)[["controller", "settled", "limit_cycle", "n_failed", "failed_scenarios"]].to_dict("records")
[{'controller': 'pi', 'settled': 2, 'limit_cycle': 1, 'n_failed': 1, 'failed_scenarios': 'mc-000'}]
"""

from __future__ import annotations

import math
from typing import Any

import pandas as pd

from tlw.design.verdict import STATUSES, Verdict

__all__ = ["STATUSES", "SEVERITY", "FAILURE_KINDS", "VERDICT_COLUMNS", "verdict_row",
           "diverged_row", "failure_kind", "worst_runs", "verdict_counts", "failed_runs"]

#: Status -> severity, most severe first (the order of the worst runs).
SEVERITY = {"diverged": 0, "end_stop": 1, "limit_cycle": 2, "not_settled": 3, "settled": 4}
#: What a failed run can be: its status, or a settled run with a chattering command.
FAILURE_KINDS = ("diverged", "end_stop", "limit_cycle", "not_settled", "command_chatter")
#: The runs-table columns of the verdict.
VERDICT_COLUMNS = ("status", "verdict_passed", "verdict_failures")


def verdict_row(verdict: Verdict) -> dict[str, Any]:
    """The runs-table columns of one verdict."""
    return {"status": verdict.status, "verdict_passed": bool(verdict.passed),
            "verdict_failures": "; ".join(verdict.failures)}


def diverged_row(why: str) -> dict[str, Any]:
    """The verdict columns of a run that left no trajectory (the plant integration failed,
    ``why``)."""
    return {"status": "diverged", "verdict_passed": False, "verdict_failures": f"diverged: {why}"}


def failure_kind(status: str, passed: bool) -> str | None:
    """The failure kind of a run of verdict ``status`` (None for a ``passed`` run)."""
    if passed:
        return None
    return "command_chatter" if status == "settled" else str(status)


def _has_verdicts(runs: pd.DataFrame) -> bool:
    return "status" in runs and "verdict_passed" in runs


def _sort_key(runs: pd.DataFrame) -> pd.DataFrame:
    key = pd.DataFrame(index=runs.index)
    key["severity"] = runs["status"].map(SEVERITY).fillna(-1) if "status" in runs else 4
    key["passed"] = runs["verdict_passed"].astype(bool) if "verdict_passed" in runs else True
    for col in ("iae_m_s", "overshoot_percent"):
        v = runs[col].astype(float) if col in runs else pd.Series(math.nan, index=runs.index)
        key[col] = -v.fillna(math.inf)          # larger first, missing first of all
    key["order"] = range(len(runs))
    return key


def worst_runs(runs: pd.DataFrame, n: int = 3) -> dict[str, list[str]]:
    """Controller -> the scenario ids of its ``n`` worst runs, worst first (module docstring)."""
    out: dict[str, list[str]] = {}
    if runs.empty:
        return out
    key = _sort_key(runs)
    for name, sub in runs.groupby(runs["controller"].astype(str), sort=False):
        order = key.loc[sub.index].sort_values(["severity", "passed", "iae_m_s", "overshoot_percent",
                                                "order"], kind="mergesort").index
        out[name] = [str(s) for s in runs.loc[order[:n], "scenario_id"]]
    return out


def verdict_counts(runs: pd.DataFrame) -> pd.DataFrame:
    """Per controller: ``n_runs``, one count per status of :data:`STATUSES`, ``n_failed`` (runs
    that did not pass), ``command_chatter`` (settled but failed) and ``failed_scenarios``
    (the ids of every failed run, in study order, comma-separated)."""
    cols = ["controller", "n_runs", *STATUSES, "command_chatter", "n_failed", "failed_scenarios"]
    if runs.empty or not _has_verdicts(runs):
        return pd.DataFrame(columns=cols)
    rows = []
    for name, sub in runs.groupby(runs["controller"].astype(str), sort=False):
        status = sub["status"].astype(str)
        passed = sub["verdict_passed"].astype(bool)
        row: dict[str, Any] = {"controller": name, "n_runs": len(sub)}
        row.update({s: int((status == s).sum()) for s in STATUSES})
        row["command_chatter"] = int(((status == "settled") & ~passed).sum())
        row["n_failed"] = int((~passed).sum())
        row["failed_scenarios"] = ", ".join(sub.loc[~passed, "scenario_id"].astype(str))
        rows.append(row)
    return pd.DataFrame(rows, columns=cols)


def failed_runs(runs: pd.DataFrame) -> pd.DataFrame:
    """Every failed run of ``runs`` (the study's runs table): controller, scenario_id, kind,
    status, failure kind and the verdict's failure lines, in study order."""
    cols = ["controller", "scenario_id", "kind", "status", "failure_kind", "failures"]
    if runs.empty or not _has_verdicts(runs):
        return pd.DataFrame(columns=cols)
    bad = runs.loc[~runs["verdict_passed"].astype(bool)]
    return pd.DataFrame({
        "controller": bad["controller"].astype(str), "scenario_id": bad["scenario_id"].astype(str),
        "kind": bad["kind"].astype(str) if "kind" in bad else "",
        "status": bad["status"].astype(str),
        "failure_kind": [failure_kind(s, p) for s, p in zip(bad["status"], bad["verdict_passed"])],
        "failures": (bad["verdict_failures"].fillna("").astype(str)
                     if "verdict_failures" in bad else "")}, columns=cols).reset_index(drop=True)
