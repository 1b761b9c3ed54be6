"""tlw design: designs, nominal step and load sweeps on the nonlinear plant; bad input exits 2."""

import json

import control
import pytest

from tlw.cli import main
from tlw.design.verdict import STATUSES, judge_arrays
from tlw.plant.standdata import read_stand_csv
from tlw.identify.modelfile import save_model
from tlw.identify.models import LinearModel
from tlw.plant.key_names import unitless_keys


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_pi_design_outputs_verdicts_and_gate(capsys, tmp_path):
    code, out, err = run(capsys, "design", "--controller", "pi", "--out", tmp_path, "--json")
    summary = json.loads(out)
    pi = summary["controllers"]["pi"]
    # The gate: exit 1 exactly when a verification failed, and every failure is listed.
    assert code == (0 if summary["passed"] else 1), err
    assert pi["passed"] == (not pi["failures"])
    assert pi["design_model_margins"]["phase_margin_deg"] == pytest.approx(
        pi["description"]["tuning"]["target_phase_margin_deg"], abs=0.5)
    assert len(pi["mass_sweep"]["mass_factor"]) == 11
    assert pi["nominal_verdict"]["status"] in STATUSES
    assert "designing and verifying pi" in err            # progress on stderr
    for name in ("pi.json", "design.json", "metrics.csv", "step_responses.png", "load_mass.png",
                 "pi_nominal.csv", "pi.mat"):
        assert (tmp_path / name).stat().st_size > 0
    # Every number in the files carries its unit in its key (or is dimensionless).
    for name in ("pi.json", "design.json"):
        assert unitless_keys(json.loads((tmp_path / name).read_text())) == [], name
    assert unitless_keys(summary) == []
    # The nominal run as stand data: the verdict recomputed from the file is the one reported.
    record = read_stand_csv(tmp_path / "pi_nominal.csv")
    meta = record.metadata
    again = judge_arrays(record["time_s"], record["reference_m"], record["true_stroke_m"],
                         record["command_V"], step_time_s=meta["step_time_s"],
                         command_limit_V=meta["command_limit_V"],
                         stroke_range_m=tuple(meta["stroke_range_m"]),
                         came_to_rest=meta.get("stopped") == "settled")
    reported = pi["nominal_verdict"]
    assert again.status == reported["status"]
    for key in ("overshoot_percent", "settling_time_s", "offset_m", "tail_peak_to_peak_m"):
        if reported[key] is None:
            assert getattr(again, key) is None, key
        else:   # the CSV holds every float bit-exactly
            assert getattr(again, key) == pytest.approx(reported[key], rel=1e-12, abs=1e-15), key
    code, _, err = run(capsys, "design", "--controller", "pi", "--out", tmp_path)
    assert code == 2 and "--force" in err


def test_a_design_that_fails_on_the_plant_exits_1_unless_the_gate_is_off(capsys, tmp_path):
    # A model with about a twentieth of the plant's gain: the PI tuned on it is some 20x too
    # strong for the plant's lightly damped resonance. On its own model it looks fine; on the
    # plant it must fail, say so and exit 1; with --no-gate the verdicts are printed, exit 0.
    sys = control.tf([0.01], [0.05, 1.0, 0.0])
    path = save_model(tmp_path / "m.json", LinearModel("tf", sys, 0.001, ("command_V",), ("stroke_m",)))
    code, out, err = run(capsys, "design", "--controller", "pi", "--model", path, "--out",
                         tmp_path / "o", "--json")
    summary = json.loads(out)
    assert "m.json" in summary["design_model"]
    assert code == 1 and not summary["passed"], err
    pi = summary["controllers"]["pi"]
    assert pi["design_model_margins"]["closed_loop_stable"]
    assert pi["nominal_verdict"]["status"] in ("limit_cycle", "diverged", "end_stop")
    code, out, _ = run(capsys, "design", "--controller", "pi", "--model", path, "--out",
                       tmp_path / "o", "--force", "--no-gate")
    assert code == 0 and "FAIL" in out and "(gate off: exit 0)" in out


@pytest.mark.parametrize("argv, message", [
    (["--controller", "bangbang"], "--controller"),
    (["--controller", "pi", "--sample-time", "-1"], "--sample-time"),
    (["--controller", "pi", "--model", "NOFILE"], "not found"),
])
def test_bad_design_input(capsys, tmp_path, argv, message):
    argv = [str(tmp_path / "none.json") if a == "NOFILE" else a for a in argv]
    code, _, err = run(capsys, "design", *argv, "--out", tmp_path / "o")
    assert code == 2 and message in err and "Traceback" not in err


def test_wrong_model_kind(capsys, tmp_path):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"format": "tlw-model", "version": 99, "kind": "arx"}))
    code, _, err = run(capsys, "design", "--controller", "pi", "--model", path, "--out", tmp_path / "o")
    assert code == 2 and "version 99" in err


def test_discrete_models_resample_through_their_continuous_equivalent():
    import numpy as np
    from tlw.design.plant_model import _d2c
    integrating = control.ss([[0, 1], [0, -3]], [[0], [2]], [[1, 0]], [[0]])
    a, b, _, _ = _d2c(control.c2d(integrating, 0.01), 0.01)
    np.testing.assert_allclose(a, integrating.A, atol=1e-9)   # logm round trip of the exact ZOH
    np.testing.assert_allclose(b, integrating.B, atol=1e-9)


def test_designs_on_worker_processes_give_the_same_results():
    from tlw.design.plant_model import design_model_from_plant
    from tlw.design_job import _evaluate_all
    from tlw.plant.params import load_params
    dm = design_model_from_plant(load_params())
    names = ["lqr", "mpc"]
    here = {n: ev for n, (ev, *_) in _evaluate_all(names, dm, 1, None)}
    there = {n: ev for n, (ev, *_) in _evaluate_all(names, dm, 2, None)}
    for name in names:
        # Seeded and independent: the same runs, the same figures, bit for bit.
        assert here[name].nominal_metrics == there[name].nominal_metrics
        assert here[name].failures == there[name].failures
        # The linear analysis agrees to rounding: multi-threaded BLAS sums in an order that
        # may differ between processes (measured differences ~1e-13 relative).
        _assert_close(here[name].plant_verification.to_dict(),
                      there[name].plant_verification.to_dict())


def _assert_close(a, b, path="verification"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _assert_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12, nan_ok=True), path
    else:
        assert a == b, path
