"""tlw report with a grey-box model file whose standard errors are tiny: the identified draws
are the estimates to 1e-9 relative, the estimates are the paper's values, so the controllers
are designed from the same linearisation and run on the same plants, and the ranking must be
the one of the same study without the model file."""

import json

import numpy as np
import pandas as pd

from tlw.cli import main
from tlw.identify.greybox_params import unit_key
from tlw.identify.modelfile import GreyBoxModel, save_model
from tlw.plant.params import load_params
from tlw.report.html import rank_controllers
from tlw.report.study import StudyResult

STUDY = """
controllers = ["pi", "pid", "lqr"]
n_montecarlo = 2
seed = 7
[scenario]
duration_s = 1.2
until_settled = false
step_m = 0.01
step_time_s = 0.1
[ranges]
mass_factor = [0.8, 1.5]
[grid]
"""

# The fit's parameters at the paper's values (plant/paper.toml), relative errors 1e-9.
FREE = {"extend": ("valve", "open_resistance_1_Pa_s2_per_m6"),
        "retract": ("valve", "open_resistance_2_Pa_s2_per_m6"),
        "capacity": ("chambers", "capacity_1_m3_per_Pa"),
        "viscous_friction": ("cylinder", "viscous_friction_N_s_per_m"),
        "coulomb_friction": ("cylinder", "coulomb_friction_N")}


def _report(capsys, tmp_path, name, *extra):
    code = main(["report", "--study", str(tmp_path / "study.toml"), "--out", str(tmp_path / name),
                 "--json", *map(str, extra)])
    out, err = capsys.readouterr()
    assert code in (0, 1), err                  # 1: the specification failed, still a report
    study = StudyResult.from_json((tmp_path / name / "runs.json").read_text())
    return json.loads(out), study


def test_tiny_standard_errors_give_the_ranking_without_the_model(capsys, tmp_path):
    (tmp_path / "study.toml").write_text(STUDY)
    p = load_params()
    est = {k: float(getattr(getattr(p, sec), key)) for k, (sec, key) in FREE.items()}
    std = {k: 1e-9 * v for k, v in est.items()}
    corr = np.full((len(FREE),) * 2, 0.2)
    np.fill_diagonal(corr, 1.0)
    model = save_model(tmp_path / "gb.json", GreyBoxModel(p, est, std, corr))

    _, plain = _report(capsys, tmp_path, "plain")
    _, with_model = _report(capsys, tmp_path, "model", "--model", model)

    mc = with_model.runs[with_model.runs["kind"] == "montecarlo"]
    for name, v in est.items():                 # the draws were made, at 1e-9 relative
        drawn = mc[f"identified_{unit_key(name)}"].to_numpy()
        assert np.all(np.abs(drawn / v - 1) < 1e-8)   # 10 standard errors
    assert "grey-box model gb.json" in with_model.settings["design_model"]
    a, b = rank_controllers(plain.runs), rank_controllers(with_model.runs)
    assert list(a["controller"]) == list(b["controller"])
    pd.testing.assert_series_equal(a["n_failed"], b["n_failed"])
