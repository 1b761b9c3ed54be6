"""The paper's findings judged on verdicts (tlw.design.evaluate.paper_findings): the rules on
hand-made evaluations whose answer is known."""

import pandas as pd
import pytest

from tlw.design.evaluate import ControllerEvaluation, paper_findings, relative_spread


def _ev(name, *, status="settled", offset=1e-6, below=False, sweep_settling=(0.5, 0.5, 0.5),
        sweep_passed=(True, True, True), iae=(1e-3, 1e-3, 1e-3), overshoot=(1.0, 1.0, 1.0)):
    nominal = {"status": status, "offset_below_resolution": below if status == "settled" else None,
               "abs_offset_m": offset if status == "settled" else None,
               "settling_time_s": sweep_settling[1], "overshoot_percent": overshoot[1], "iae_m_s": iae[1]}
    sweep = pd.DataFrame({"mass_factor": [0.5, 1.0, 2.0], "passed": list(sweep_passed),
                          "settling_time_s": list(sweep_settling), "overshoot_percent": list(overshoot),
                          "iae_m_s": list(iae)})
    return ControllerEvaluation(name, {}, None, nominal, sweep, pd.DataFrame(), None)


def _finding(found, letter):
    return next(f for f in found if f["claim"].startswith(f"({letter})"))


def test_a_is_undecided_when_several_offsets_are_below_the_resolution():
    evs = {"pi": _ev("pi", below=True, offset=0.1e-6), "lqr": _ev("lqr", below=True, offset=0.2e-6)}
    assert _finding(paper_findings(evs), "a")["holds"] is None


def test_a_holds_or_not_by_the_settled_offsets():
    evs = {"pi": _ev("pi", offset=2e-6), "lqr": _ev("lqr", offset=5e-6)}
    assert _finding(paper_findings(evs), "a")["holds"] is True
    evs = {"pi": _ev("pi", status="limit_cycle"), "lqr": _ev("lqr", offset=5e-6)}
    found = _finding(paper_findings(evs), "a")
    assert found["holds"] is False and found["evidence"]["not_settled"] == ["pi"]


def test_d_compares_relative_spreads_of_the_figures_both_sweeps_have():
    flat = _ev("deadbeat", sweep_settling=(0.30, 0.30, 0.33))
    steep = _ev("pi", sweep_settling=(0.4, 0.5, 0.9), iae=(1e-3, 1.2e-3, 2e-3),
                overshoot=(1.0, 2.0, 4.0))
    found = _finding(paper_findings({"pi": steep, "deadbeat": flat}), "d")
    assert found["holds"] is True
    own = found["evidence"]["deadbeat_own_tuning"]
    # (0.33 - 0.30) / 0.30 = 0.1 and (0.9 - 0.4) / 0.5 = 1.0
    assert own["relative_spread"]["settling_time_s"] == pytest.approx(0.1)
    assert found["evidence"]["pi"]["relative_spread"]["settling_time_s"] == pytest.approx(1.0)
    assert own["compared"] == ["settling_time_s", "overshoot_percent", "iae_m_s"]
    # A sweep with a run that never settled has no settling-time spread: the figure drops out
    # of the comparison, the others decide; here the dead-beat's IAE spreads more: no.
    unsettled = _ev("deadbeat", sweep_settling=(0.3, 0.3, None), sweep_passed=(True, True, False),
                    iae=(1e-3, 1e-3, 3e-3))
    found = _finding(paper_findings({"pi": steep, "deadbeat": unsettled}), "d")
    assert found["evidence"]["deadbeat_own_tuning"]["compared"] == ["overshoot_percent", "iae_m_s"]
    assert found["holds"] is False


def test_d_is_judged_at_the_pis_speed_too():
    steep = _ev("pi", sweep_settling=(0.4, 0.5, 0.9), iae=(1e-3, 1.2e-3, 2e-3),
                overshoot=(1.0, 2.0, 4.0))
    fast = _ev("deadbeat", sweep_settling=(0.30, 0.30, 0.33))
    slow = _ev("deadbeat", sweep_settling=(1.0, 2.0, 4.0)).mass_sweep     # spreads 1.5 > 1.0
    found = _finding(paper_findings({"pi": steep, "deadbeat": fast},
                                    deadbeat_matched=(0.4, slow)), "d")
    assert found["holds"] is False
    assert "deadbeat_slowed_to_pi_rise_time" in found["evidence"]
    assert found["evidence"]["deadbeat_slowed_period_s"] == 0.4


def test_relative_spread_needs_every_run():
    frame = pd.DataFrame({"x": [1.0, None, 3.0]})
    assert relative_spread(frame, "x", 2.0) is None
    assert relative_spread(pd.DataFrame({"x": [1.0, 3.0]}), "x", 2.0) == pytest.approx(1.0)
