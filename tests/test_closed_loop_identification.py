"""Closed-loop small-signal identification: the held (creeping) experiment's record, the
two-stage method's recovery of the plant's linearisation, the direct method beside it, and
the command line path."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from tlw.identify.closed_loop import identify_closed_loop, stage_one
from tlw.identify.experiment import Experiment
from tlw.identify.oe import OutputError
from tlw.plant.errors import ParameterError
from tlw.plant.held_experiment import MIN_DAC_STEPS, HeldSettings, excitation_warning, held_experiment
from tlw.plant.params import load_params
from tlw.plant.standdata import read_stand_csv

from conftest import recipe
from test_hold_model import _holding_truth, assert_holds_the_centred_valve
from test_small_signal import _truth, assert_recovers_the_operating_point

DATA = Path(__file__).resolve().parents[1] / "data"
# structure -> (order, options) of the small-signal recipes (identified_designs.STRUCTURES)
RECIPES = {"oe": ((3, 4, 1), {"integrator": True}), "arx": ((4, 4, 1), {}), "tf": ((3, 1), {"integrator": True}),
           "ss": ((4,), {"feedthrough": False}), "frf": ((3, 0), {"integrator": True})}


@pytest.fixture(scope="module")
def record():
    """The default experiment at 0 kg: Kp by the gain-margin rule, creeping at 12 mm/s,
    5 mV multisine on the command, 3 periods of 4 s."""
    return held_experiment(load_params(), HeldSettings(), seed=7)


def test_the_record_holds_the_loop_it_states():
    params = load_params()
    data = held_experiment(params, HeldSettings(period_s=2.0, periods=1), seed=2)
    f, small = data.frame, data.metadata["small_signal"]
    assert {"time_s", "command_V", "stroke_m", "pressure_1_Pa", "pressure_2_Pa", "servo_command_V",
            "reference_m", "excitation_V"} <= set(f.columns)
    loop, exc = small["loop"], small["excitation"]
    assert small["kind"] == "held" and exc["at"] == "command" and exc["column"] == "excitation_V"
    assert (exc["period_s"], exc["f_min_Hz"], exc["f_max_Hz"]) == (2.0, 0.25, 10.0)
    # The gain-margin rule on the centred valve's linearisation: GM 4, crossover far below wn.
    assert loop["gain_margin"] == pytest.approx(4.0) and loop["stable_on_linearisation"]
    assert loop["crossover_rad_per_s"] < 0.05 * loop["resonance_rad_per_s"]
    # The loop fed back the recorded (noisy, quantised) stroke: its law holds to rounding.
    v = loop["kp_V_per_m"] * (f["reference_m"] - f["stroke_m"]) + f["excitation_V"]
    assert np.max(np.abs(v - f["servo_command_V"])) < 1e-12
    u = f["command_V"].to_numpy()
    assert np.all(np.abs(u) > params.valve.dead_zone_V)       # the inverse dead zone, one side
    # Stable and tracking: the stroke trails the creeping reference by the stated lead.
    error = f["reference_m"] - f["stroke_m"] - loop["tracking_lead_m"]
    assert np.max(np.abs(error)) < 5e-3 and small["stuck_fraction"] == 0.0
    assert np.all(np.diff(f["stroke_m"].to_numpy()[::10]) > 0)


def test_a_held_set_point_sticks_and_settings_are_checked():
    # Held still, the Coulomb friction sticks the piston for most of the record.
    data = held_experiment(load_params(), HeldSettings(period_s=2.0, periods=1, creep_rate_m_per_s=0.0,
                                                       command_amplitude_V=0.02), seed=1)
    assert data.metadata["small_signal"]["stuck_fraction"] > 0.5
    with pytest.raises(ParameterError, match="excitation_at"):
        HeldSettings(excitation_at="valve")
    with pytest.raises(ParameterError, match="stroke rate falls"):
        held_experiment(load_params(), HeldSettings(period_s=2.0, periods=1, command_amplitude_V=0.05))


@pytest.mark.parametrize("structure", list(RECIPES))
def test_two_stage_recovers_the_linearisation(record, structure):
    order, options = RECIPES[structure]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = identify_closed_loop([record], structure=structure, order=order, **options)
    m, op = report.figures["model"], report.figures["operating_point"]
    assert report.figures["dead_zone"] == "outside"
    # Stable, but for the integrator: the subspace model places it at +0.02 rad/s (measured),
    # below the record's resolution (1 / 12 s) with the creep's drift removed.
    poles = sorted((complex(*p) for p in m["poles_rad_per_s"]), key=abs)
    assert m["stable"] or (abs(poles[0]) < 1.0 / 12.0 and all(p.real < 0 for p in poles[1:]))
    # At the record's operating point (the valve 0.04 V beyond its dead zone, creeping): the
    # bands of a model to design from, resonance 5 %, damping 30 %, gain 10 %.
    assert_recovers_the_operating_point(m, op)
    # Against the centred valve: resonance and damping within the same bands (measured
    # +21..+28 % damping: the creep's opening adds K_c); the gain is the extending side's
    # slope, 1.5x the centred valve's two-sided mean (+30..+35 % measured), so not compared.
    truth = _holding_truth(0)
    assert m["resonance_rad_per_s"] == pytest.approx(truth["resonance_rad_per_s"], rel=0.05)
    assert m["damping"] == pytest.approx(truth["damping"], rel=0.30)
    stage = report.figures["closed_loop"]["stage_one"][0]
    assert stage["fir_taps"] == 400 and stage["explained_input_variance_percent"] > 90


def test_the_direct_method_beside_the_two_stage_one(record):
    # On this stand the loop's gain is small (1.7 V/m) and the encoder fine: the noise reaches
    # the input 30 dB below the excitation, so the direct method is acceptable here and both
    # agree (measured within 2.5 % in damping).
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        direct = identify_closed_loop([record], structure="oe", order=(3, 4, 1), method="direct")
    m, op = direct.figures["model"], direct.figures["operating_point"]
    assert_recovers_the_operating_point(m, op)
    assert direct.figures["closed_loop"]["method"] == "direct"


def test_a_multisine_under_two_dac_steps_is_flagged():
    quantum = load_params().stand.command_quantum_V
    small = {"excitation": {"at": "command", "amplitude_V": 0.01}, "loop": {"kp_V_per_m": 1.72}}
    assert excitation_warning(small, quantum) is None                      # 2.05 steps
    small["excitation"]["amplitude_V"] = 0.009
    assert "9 mV peak, 1.8 steps" in excitation_warning(small, quantum)
    # On the reference the loop's gain scales it: 3 mm x 1.72 V/m = 5.2 mV at the valve.
    small["excitation"] = {"at": "reference", "amplitude_m": 0.003}
    assert "5.16 mV peak, 1.1 steps" in excitation_warning(small, quantum)
    assert MIN_DAC_STEPS == 2.0


def test_two_stage_removes_the_feedback_bias_the_direct_method_has():
    # A sampled first-order plant 0.2 / (z - 0.9) in a proportional loop (K = 2) with slowly
    # varying output noise: the direct OE estimate is pulled towards the controller's inverse,
    # the two-stage one is not (measured over seeds 0-5: |G(e^0.3j)| off by 75-81 % directly,
    # 5-17 % in two stages).
    rng = np.random.default_rng(3)
    period, n_periods, k = 200, 40, 2.0
    x = np.tile(rng.standard_normal(period), n_periods)
    noise = 0.15 * lfilter([1.0], [1.0, -0.95], rng.standard_normal(x.size))
    y = np.zeros(x.size)
    u = np.zeros(x.size)
    for t in range(x.size):
        y[t] = 0.9 * y[t - 1] + 0.2 * u[t - 1] if t else 0.0
        u[t] = x[t] - k * (y[t] + noise[t])
    keep = slice(period, None)               # after one period: periodic steady state
    z = np.exp(0.3j)

    def gain_error(inp):
        exp = Experiment.from_arrays(inp, (y + noise)[keep], 0.01)
        b, f = OutputError(1, 1, 1).fit(exp).model_.parameters
        return abs(abs(b / (z + f)) / abs(0.2 / (z - 0.9)) - 1)
    u_fit, _ = stage_one(x[keep], u[keep], period)
    assert gain_error(u_fit) < 0.25
    assert gain_error(u[keep]) > 0.5


def test_cli_held_experiment_then_closed_loop_identification(cli, tmp_path):
    out = tmp_path / "held.csv"
    code, stdout, err = cli("experiment", "--kind", "held", "--period", "2", "--periods", "2",
                            "--seed", "5", "--out", out)
    assert code == 0, err
    assert "held by Kp" in stdout and "creeping +12.0 mm/s" in stdout
    # The default 5 mV is one step of the 12-bit DAC: said, since it can bias the gain.
    assert "warning: the multisine reaches the valve with a 5 mV peak, 1.0 steps of the 4.88 mV DAC" in stdout
    assert read_stand_csv(out).metadata["small_signal"]["excitation"]["column"] == "excitation_V"
    code, stdout, err = cli("identify", out, "--closed-loop", "--model", "oe", "--order", "3,4,1",
                            "--decimate", "10", "--out", tmp_path / "m.json", "--json")
    assert code == 0, err
    figures = json.loads(stdout)["figures"]
    assert figures["closed_loop"]["method"] == "two-stage" and figures["dead_zone"] == "outside"
    assert any("1.0 steps of the 4.88 mV DAC" in w for w in figures["warnings"])
    wn, zeta, _ = _truth(figures["operating_point"], 1.0)
    assert figures["model"]["resonance_rad_per_s"] == pytest.approx(wn, rel=0.05)
    assert figures["model"]["damping"] == pytest.approx(zeta, rel=0.30)
    sliding = tmp_path / "s.csv"
    assert cli("experiment", "--period", "2", "--periods", "1", "--out", sliding)[0] == 0
    code, _, err = cli("identify", sliding, "--closed-loop", "--model", "oe", "--out", tmp_path / "x.json")
    assert code == 2 and "--closed-loop: expected closed-loop records" in err


# ARX, tf and ss pass too (measured: resonance -0.0 / +0.4 / +0.0 %, damping +1.8 / -0.3 /
# -1.5 %, gain -4.2 / -4.2 / -4.6 %) but take 5-20 s of fits each; the record-by-record test
# above covers them. OE (with its integrator) is within 1.2 % in damping and 4.8 % in gain.
# At 300 kg (measured, resonance / damping / gain): OE +0.2 / +16.1 / -0.3 %, ARX +0.2 / +16.9 /
# -3.0 %, tf +0.4 / +15.8 / -1.0 %, ss +0.1 / +12.2 / -4.0 %, FRF +0.0 / +2.3 / -4.7 %.
@pytest.mark.parametrize("structure, payload", [("oe", 0), ("frf", 0), ("ss", 300)])
def test_the_centred_valve_from_the_bundled_closed_loop_records(cli, tmp_path, structure, payload):
    files = sorted(DATA.glob(f"held_*_payload{payload}kg.csv"))
    assert len(files) == 4
    # Stage 1's FIR spans one period at the fitted rate: the FRF's recipe (1 kHz) decimated too.
    options = recipe(structure) + (["--decimate", "10"] if structure == "frf" else [])
    code, out, err = cli("identify", *files, "--closed-loop", "--hold", "--model", structure,
                         *options, "--out", tmp_path / "hold.json", "--json")
    assert code == 0, err
    figures = json.loads(out)["figures"]
    # What test_hold_model.py compares the sliding records' extrapolation against, with the
    # bands of a model to design from: resonance 5 %, damping 30 %, gain 10 % (measured:
    # OE +0.0 %, -1.2 %, -4.8 %; FRF at 100 Hz +0.4 %, +14 %, -3.8 %).
    assert_holds_the_centred_valve(figures["model"], payload)
    assert figures["closed_loop"]["method"] == "two-stage" and figures["dead_zone"] == "outside"


@pytest.mark.parametrize("name", [p.stem for p in sorted(DATA.glob("held_*_payload300kg.csv"))])
def test_oe_of_a_bundled_300kg_record_at_its_operating_point(name):
    # Each record's own OE model (the recipe: integrator fixed) against the plant linearised
    # where the record was taken: the bands of a model to design from (measured over the four:
    # resonance within 1.1 %, damping within 13.2 %, gain within 3.2 %; with a free
    # integrating pole the 24 mm/s extending record read the gain 13.2 % low).
    order, options = RECIPES["oe"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = identify_closed_loop([read_stand_csv(DATA / f"{name}.csv")], structure="oe",
                                      order=order, decimate=10, **options)
    m, op = report.figures["model"], report.figures["operating_point"]
    assert op["payload_kg"] == 300.0 and report.model.settings["integrator"]
    assert_recovers_the_operating_point(m, op)
    assert min(abs(complex(*p)) for p in m["poles_rad_per_s"]) < 1e-6      # the fixed z = 1
