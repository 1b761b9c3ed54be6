"""Designs from identified models checked over draws of the identified parameters."""

from dataclasses import replace

import numpy as np
import pytest

from tlw.design.catalogue import build_controller
from tlw.design.plant_model import design_model_from_file
from tlw.design.robust_margins import FLAG_FRACTION, margins_over_draws
from tlw.identify.model_draws import parameter_draws, system_from_parameters
from tlw.identify.modelfile import load_model
from tlw.plant.params import load_params

DATA = "data/sliding_{}_0.1V_payload0kg.csv"


@pytest.fixture(scope="module")
def arx_file(tmp_path_factory):
    from pathlib import Path

    from tlw.cli import main
    root = Path(__file__).resolve().parents[1]
    out = tmp_path_factory.mktemp("robust") / "arx.json"
    code = main(["identify", str(root / DATA.format("extend")), str(root / DATA.format("retract")),
                 "--model", "arx", "--order", "4,4,1", "--decimate", "10", "--out", str(out)])
    assert code == 0
    return out


def test_the_nominal_parameters_rebuild_the_model(arx_file):
    model = load_model(arx_file)
    rebuilt = system_from_parameters(model, model.parameters)
    z = np.exp(1j * np.logspace(-3, np.log10(np.pi), 30))
    np.testing.assert_allclose(np.asarray(rebuilt(z)).ravel(), np.asarray(model.sys(z)).ravel(),
                               rtol=1e-10)


def test_draws_have_the_models_mean_and_covariance(arx_file):
    model = load_model(arx_file)
    draws = parameter_draws(model, 4000, seed=3)
    std = np.sqrt(np.diag(model.covariance))
    assert np.all(np.abs(draws.mean(axis=0) - model.parameters) < 4 * std / np.sqrt(4000))
    ratio = draws.std(axis=0, ddof=1) / std
    assert np.all(np.abs(ratio - 1) < 4 / np.sqrt(2 * 3999))


def test_a_design_is_flagged_when_the_data_leave_the_plant_uncertain(arx_file):
    """The identified covariance leaves the LQR's margins (12.7 dB, 46 deg on the model) met
    in every draw; the same model with standard errors 10x larger (data that pin the plant
    down far less) misses them in more than 5 % of the draws: flagged. (The PI, tuned to 7 dB
    on the model, misses 6 dB in about 10 % of the draws already at the identified
    covariance.)"""
    model = load_model(arx_file)
    dm = design_model_from_file(arx_file, load_params())
    lqr = build_controller("lqr", dm)
    tight = margins_over_draws(lqr, model, dm, n_draws=25, seed=1)
    assert tight.below_target_fraction <= FLAG_FRACTION and not tight.flagged
    loose = replace(model, covariance=100.0 * np.asarray(model.covariance))
    wide = margins_over_draws(lqr, loose, dm, n_draws=25, seed=1)
    assert wide.below_target_fraction > FLAG_FRACTION and wide.flagged
    assert wide.quantiles["phase_margin_deg"]["p5"] < tight.quantiles["phase_margin_deg"]["p5"]
    assert "FLAGGED" in wide.summary()
