"""The plant at the centred valve from sliding records at two openings per direction, against
the plant's own linearisation there (dead zone compensated), for every linear structure."""

import json
from pathlib import Path

import control
import pytest

from tlw.design.plant_model import design_model_from_plant
from tlw.identify.experiment import IdentificationError
from tlw.identify.hold import hold_model
from tlw.identify.models import LinearModel
from tlw.identify.summary import model_summary
from tlw.plant.params import load_params
from tlw.plant.standdata import read_stand_csv
from tlw.identified_designs import STRUCTURES

from conftest import recipe
from test_small_signal import assert_recovers_the_operating_point

DATA = Path(__file__).resolve().parents[1] / "data"



def _holding_truth(payload_kg: float) -> dict:
    dm = design_model_from_plant(load_params().with_load(payload_kg=payload_kg))
    return model_summary(LinearModel("tf", control.tf(dm.sys_c), 0.01, ("command_V",), ("stroke_m",)))


def assert_holds_the_centred_valve(m: dict, payload_kg: float, gain_rel: float = 0.10) -> None:
    """A centred-valve model's summary ``m`` against the plant's linearisation there: the
    acceptance bands of a model to design from (resonance 5 %, damping 30 %, gain ``gain_rel``,
    compared at the model's own low frequency)."""
    truth = _holding_truth(payload_kg)
    assert m["resonance_rad_per_s"] == pytest.approx(truth["resonance_rad_per_s"], rel=0.05)
    assert m["damping"] == pytest.approx(truth["damping"], rel=0.30)
    w = m["low_frequency_rad_per_s"]
    assert m["low_frequency_gain_m_per_V"] == pytest.approx(
        truth["low_frequency_gain_m_per_V"] * truth["low_frequency_rad_per_s"] / w, rel=gain_rel)


@pytest.mark.parametrize("structure, payload", [(s, 0) for s in STRUCTURES] + [("ss", 300)])
def test_the_centred_valve_from_sliding_records(cli, tmp_path, structure, payload):
    files = sorted(DATA.glob(f"sliding_*_payload{payload}kg.csv"))
    assert len(files) == 4
    code, out, err = cli("identify", *files, "--hold", "--model", structure,
                         *recipe(structure), "--out", tmp_path / "hold.json", "--json")
    assert code == 0, err
    figures = json.loads(out)["figures"]
    truth = _holding_truth(payload)
    # The acceptance bands (measured for OE with its integrator: resonance -0.3 %, damping
    # +1.3 %, gain -5.8 %; with a free integrating pole the gain read 12.4 % low).
    assert_holds_the_centred_valve(figures["model"], payload)
    # The sliding records' own damping is 1.4-2.5x the centred valve's: the reason for all this.
    sliding = [r["model"]["damping"] for r in figures["records"]]
    assert min(sliding) > 1.3 * truth["damping"]
    # Each record's own model against the plant's linearisation at the record's operating
    # point: the identification-for-control bands (resonance 5 %, damping 30 %, gain 10 %).
    for record, path in zip(figures["records"], files):
        f_min = read_stand_csv(path).metadata["small_signal"]["excitation"]["period_s"] ** -1
        assert_recovers_the_operating_point(record["model"], record["operating_point"], f_min)
    assert figures["operating_point"]["command_bias_V"] == 0.0 and figures["dead_zone"] == "outside"


def _servo(wn, zeta, kv, bias, direction=1, payload=0.0):
    sys = control.tf([kv * wn * wn], [1, 2 * zeta * wn, wn * wn, 0])
    op = {"stroke_m": 2.0, "command_bias_V": direction * (0.3 + bias), "stroke_rate_m_per_s": 0.01,
          "pressure_1_Pa": 1e6, "pressure_2_Pa": 1e6, "payload_kg": payload, "direction": direction,
          "dead_zone_V": 0.3}
    return LinearModel("tf", sys, 0.01, ("command_V",), ("stroke_m",), settings={"operating_point": op})


def test_extrapolation_is_linear_in_the_opening_and_averages_the_directions():
    # Damping affine in the opening (0.03 + 0.2 x), gains per direction: exact recovery.
    models = [_servo(26.0, 0.03 + 0.2 * x, 0.3, x) for x in (0.1, 0.2)]
    models += [_servo(26.0, 0.03 + 0.1 * x, 0.1, x, direction=-1) for x in (0.1, 0.3)]
    m = model_summary(hold_model(models))
    assert m["resonance_rad_per_s"] == pytest.approx(26.0, rel=1e-9)
    assert m["damping"] == pytest.approx(0.03, rel=1e-9)
    held = hold_model(models)
    num, den = held.sys.num[0][0], held.sys.den[0][0]
    assert num[-1] / den[-2] == pytest.approx(0.2, rel=1e-9)    # K_v: the mean of 0.3 and 0.1


@pytest.mark.parametrize("models, message", [
    ([_servo(26, 0.04, 0.3, 0.1)], "two or more"),
    ([_servo(26, 0.04, 0.3, 0.1), _servo(26, 0.05, 0.3, 0.11)], "0.02 V apart"),
    ([_servo(26, 0.04, 0.3, 0.1), _servo(26, 0.05, 0.3, 0.2, payload=300.0)], "one load"),
])
def test_models_that_cannot_be_extrapolated_are_refused(models, message):
    with pytest.raises(IdentificationError, match=message):
        hold_model(models)


def test_hold_refuses_records_that_are_not_sliding(cli, tmp_path):
    code, _, err = cli("identify", DATA / "prbs_payload0kg.csv", DATA / "step_payload0kg.csv",
                       "--hold", "--model", "arx", "--out", tmp_path / "h.json")
    assert code == 2 and "--hold: expected sliding" in err and not (tmp_path / "h.json").exists()
