"""tlw identify: stand CSVs in, a validated model file and plots out; bad input exits 2."""

import json
import warnings
from pathlib import Path

import pytest

from tlw.cli import main
from tlw.identify.modelfile import load_model

DATA = Path(__file__).resolve().parents[1] / "data"


def run(capsys, *argv):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_arx_model_file_and_plots(capsys, tmp_path):
    out = tmp_path / "arx.json"
    code, stdout, err = run(capsys, "identify", DATA / "prbs_payload0kg.csv", "--model", "arx",
                            "--order", "4,4,1", "--decimate", "10", "--out", out, "--json")
    assert code == 0, err
    summary = json.loads(stdout)
    entry = summary["figures"]["validation"][0]
    # The bundled PRBS through the dead zone and the A1/A2 asymmetry: a linear model at
    # 100 Hz reaches 88 % in free run (measured), near 100 % one step ahead.
    assert entry["fit_percent_simulation"][0] > 80
    assert entry["fit_percent_1_step_prediction"][0] > 99
    model = load_model(out)
    assert model.kind == "arx" and model.sys.dt == pytest.approx(0.01)
    assert model.covariance.shape == (8, 8)
    content = json.loads(out.read_text())
    assert len(content["data"][0]["sha256"]) == 64 and content["settings"]["decimate"] == 10
    assert (tmp_path / "arx.compare.png").stat().st_size > 0 and (tmp_path / "arx.residuals.png").exists()


def test_greybox_from_the_cli(capsys, tmp_path):
    out = tmp_path / "gb.json"
    files = [DATA / f"{s}_payload0kg.csv" for s in ("step", "prbs")]
    code, stdout, err = run(capsys, "identify", *files, "--model", "greybox",
                            "--free", "coulomb_friction,viscous_friction", "--out", out, "--json")
    assert code == 0, err
    model = load_model(out)
    # The bundled records were simulated with the paper's values (920 N, 1000 N s/m).
    assert model.estimates["coulomb_friction"] == pytest.approx(920.0, rel=0.02)
    assert model.estimates["viscous_friction"] == pytest.approx(1000.0, rel=0.05)


@pytest.mark.parametrize("argv, message", [
    (["--model", "neural"], "--model"),
    (["--model", "arx", "--order", "4,4"], "order"),
    (["--model", "arx", "--split", "1.5"], "--split"),
    (["--model", "greybox"], "--free"),
])
def test_bad_identify_input(capsys, tmp_path, argv, message):
    code, _, err = run(capsys, "identify", DATA / "step_payload0kg.csv", *argv, "--out", tmp_path / "m.json")
    assert code == 2 and message in err and "Traceback" not in err


def test_missing_column_is_reported(capsys, tmp_path):
    code, _, err = run(capsys, "identify", DATA / "step_payload0kg.csv", "--model", "arx",
                       "--outputs", "velocity_m_per_s", "--out", tmp_path / "m.json")
    assert code == 2 and "velocity_m_per_s" in err
