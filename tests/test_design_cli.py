"""tlw design: designs, nominal step and load sweeps on the nonlinear plant; bad input exits 2."""

import json

import control
import pytest

from tlw.cli import main
from tlw.identify.modelfile import save_model
from tlw.identify.models import LinearModel


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_pi_design_outputs(capsys, tmp_path):
    code, out, err = run(capsys, "design", "--controller", "pi", "--out", tmp_path, "--json")
    assert code == 0, err
    summary = json.loads(out)
    pi = summary["controllers"]["pi"]
    assert pi["margins"]["phase_margin_deg"] == pytest.approx(60.0, abs=0.5)
    assert len(pi["mass_sweep"]["mass_factor"]) == 11
    assert pi["nominal"]["overshoot_pct"] < 60
    for name in ("pi.json", "design.json", "metrics.csv", "step_responses.png", "load_mass.png"):
        assert (tmp_path / name).stat().st_size > 0
    code, _, err = run(capsys, "design", "--controller", "pi", "--out", tmp_path)
    assert code == 2 and "--force" in err


def test_design_from_a_model_file(capsys, tmp_path):
    # A continuous integrator-plus-lag model of the axis, as tlw identify --model tf writes.
    sys = control.tf([0.22], [0.05, 1.0, 0.0])
    path = save_model(tmp_path / "m.json", LinearModel("tf", sys, 0.001, ("command_V",), ("stroke_m",)))
    code, out, err = run(capsys, "design", "--controller", "pi", "--model", path, "--out", tmp_path / "o", "--json")
    assert code == 0, err
    assert "m.json" in json.loads(out)["design_model"]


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
