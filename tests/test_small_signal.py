"""Small-signal experiments for control: the sliding record, and every linear estimator's
recovery of the plant's own linearisation at the record's operating point."""

import json
from pathlib import Path

import control
import numpy as np
import pytest

from tlw.identify.experiment import Experiment
from tlw.identify.summary import data_warnings, remove_drift
from tlw.plant.errors import ParameterError
from tlw.plant.linearise import linearise
from tlw.plant.params import load_params
from tlw.plant.small_signal import SlidingSettings, sliding_experiment
from tlw.plant.standdata import read_stand_csv
from tlw.identified_designs import STRUCTURES

from conftest import recipe

DATA = Path(__file__).resolve().parents[1] / "data"
# The 0 kg records are checked record by record in test_hold_model.py (the same fits).
FILES = ("sliding_extend_0.1V_payload300kg",)



def assert_recovers_the_operating_point(summary: dict, op: dict, f_min_Hz: float = 0.0) -> None:
    """A model's resonance, damping and gain against the plant linearised at ``op``: the
    acceptance bands of a model to design from (5 %, 30 %, 10 %). The gain is compared where
    the record was excited (at or above its lowest line ``f_min_Hz``), not extrapolated."""
    wn, zeta, gain = _truth(op, summary["low_frequency_rad_per_s"])
    assert summary["resonance_rad_per_s"] == pytest.approx(wn, rel=0.05)
    assert summary["damping"] == pytest.approx(zeta, rel=0.30)
    if summary["low_frequency_rad_per_s"] >= 2 * np.pi * f_min_Hz:
        assert summary["low_frequency_gain_m_per_V"] == pytest.approx(gain, rel=0.10)


def _truth(op: dict, w_rad_per_s: float):
    """Resonance, damping and |G(j w)| of the plant linearised at the record's operating point."""
    params = load_params().with_load(payload_kg=op["payload_kg"])
    lin = linearise(params, op["stroke_m"], op["command_bias_V"], dead_zone="physical")
    sys = control.ss(lin.ss.A, lin.ss.B, lin.ss.C[:1], lin.ss.D[:1])
    pair = [p for p in sys.poles() if p.imag > 1e-9][0]
    return abs(pair), -pair.real / abs(pair), abs(complex(np.squeeze(sys(1j * w_rad_per_s))))


@pytest.mark.parametrize("name", FILES)
@pytest.mark.parametrize("structure", list(STRUCTURES))
def test_estimators_recover_the_linearisation_at_the_operating_point(cli, tmp_path, name, structure):
    code, out, err = cli("identify", DATA / f"{name}.csv", "--model", structure,
                         *recipe(structure), "--out", tmp_path / "m.json", "--json")
    assert code == 0, err
    figures = json.loads(out)["figures"]
    summary, op = figures["model"], figures["operating_point"]
    assert figures["dead_zone"] == "outside" and op["payload_kg"] == 300.0
    assert_recovers_the_operating_point(summary, op)
    assert summary["stable"] and not figures["warnings"][1:]


def test_large_signal_records_are_flagged(cli, tmp_path):
    code, out, err = cli("identify", DATA / "prbs_payload0kg.csv", "--model", "arx",
                         "--order", "4,4,1", "--decimate", "10", "--out", tmp_path / "m.json", "--json")
    assert code == 0, err
    figures = json.loads(out)["figures"]
    assert figures["dead_zone"] == "inside" and figures["operating_point"] is None
    assert any("dead zone" in w and "large-signal" in w for w in figures["warnings"])


def test_the_sliding_record_stays_out_of_the_dead_zone_and_slides():
    params = load_params()
    data = sliding_experiment(params, SlidingSettings(periods=1, period_s=2.0), seed=4)
    op = data.metadata["small_signal"]["operating_point"]
    u = data.frame["command_V"].to_numpy()
    stroke = data.frame["stroke_m"].to_numpy()
    assert np.min(np.abs(u)) > params.valve.dead_zone_V
    # Centred on mid-stroke: the record's middle within 2 mm of the operating stroke.
    assert stroke[stroke.size // 2] == pytest.approx(op["stroke_m"], abs=2e-3)
    assert np.all(np.diff(stroke[::10]) > 0)       # extends throughout (10 ms apart)
    exp = remove_drift(Experiment.from_stand(data))
    assert not data_warnings([exp], dead_zone_V=params.valve.dead_zone_V, stroke_range_m=(1.4, 2.6))


def test_settings_that_would_spoil_the_record_are_refused():
    params = load_params()
    with pytest.raises(ParameterError, match="amplitude_V: expected less than bias_excess_V"):
        SlidingSettings(amplitude_V=0.1, bias_excess_V=0.1)
    with pytest.raises(ParameterError, match="outside"):
        sliding_experiment(params, SlidingSettings(periods=20))
    # 0.07 V on a 0.1 V excess reverses the stroke rate at the resonance.
    with pytest.raises(ParameterError, match="stroke rate falls"):
        sliding_experiment(params, SlidingSettings(amplitude_V=0.07, periods=1))


def test_cli_experiment_writes_a_record_the_identification_reads(cli, tmp_path):
    out = tmp_path / "s.csv"
    code, stdout, err = cli("experiment", "--direction", "retract", "--period", "2",
                            "--periods", "1", "--out", out)
    assert code == 0, err and "sliding at -0.4 V" in stdout
    data = read_stand_csv(out)
    assert data.metadata["small_signal"]["operating_point"]["direction"] == -1
    code, _, err = cli("experiment", "--amplitude", "0.2", "--out", tmp_path / "t.csv")
    assert code == 2 and "amplitude_V" in err and not (tmp_path / "t.csv").exists()
