"""One naming rule for every key tlw writes: snake_case, no spaces, and a number with a unit
carries it as the key's suffix (tlw.plant.key_names). Checked here on the commands' JSON;
the design and report files are checked where their tests write them."""

import contextlib
import io
import json
import warnings
from pathlib import Path

import pytest

from tlw.cli import main
from tlw.plant.key_names import has_unit, unitless_keys

DATA = Path(__file__).resolve().parents[1] / "data"


def _keys(obj):
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield key
            yield from _keys(value)
    elif isinstance(obj, list):
        for value in obj:
            yield from _keys(value)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """The JSON of the short commands and the identification's model file."""
    tmp = tmp_path_factory.mktemp("json")
    runs = {"kinematics": ["kinematics", "--stroke", "2.0", "--stroke-rate", "0.3", "--json"],
            "linearise": ["linearise", "--stroke", "2.0", "--command", "1.0", "--json"],
            "simulate": ["simulate", "--signal", "step", "--duration", "1", "--seed", "1",
                         "--out", str(tmp / "run.csv"), "--json"],
            "identify": ["identify", str(DATA / "prbs_payload0kg.csv"), "--model", "arx",
                         "--order", "4,4,1", "--decimate", "10", "--out", str(tmp / "arx.json"),
                         "--json"]}
    out = {}
    for name, argv in runs.items():
        buffer = io.StringIO()
        with warnings.catch_warnings(), contextlib.redirect_stdout(buffer), \
                contextlib.redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore")
            assert main(argv) == 0, name
        out[name] = json.loads(buffer.getvalue())
    out["model file"] = json.loads((tmp / "arx.json").read_text())
    return out


def test_every_number_carries_its_unit_or_is_dimensionless(outputs):
    for name, data in outputs.items():
        assert unitless_keys(data) == [], name


def test_keys_have_no_spaces_and_one_spelling_per_unit(outputs):
    for name, data in outputs.items():
        for key in _keys(data):
            assert " " not in key and "-" not in key, (name, key)
            assert not key.endswith(("_pct", "_rad_s", "_sec", "_ms", "_mm")), (name, key)


@pytest.mark.parametrize("key, expected", [
    ("iae_m_s", True), ("omega3_rad_per_s", True), ("kd_V_s_per_m", True),
    ("open_resistance_1_Pa_s2_per_m6", True), ("Q_output_per_m2", True),
    ("rate_V_per_sample", True), ("overshoot_percent", True),
    ("iae", False), ("gain", False), ("stroke", False), ("extend", False)])
def test_the_rule_recognises_units(key, expected):
    assert has_unit(key) is expected


def test_a_table_by_name_takes_the_unit_of_its_key():
    assert unitless_keys({"abs_offset_m": {"pi": 1e-6, "lqr": 2e-6}}) == []
    assert unitless_keys({"evidence": {"pi": 1e-6}}) == ["evidence.pi"]
    assert unitless_keys({"mass_sweep": [{"offset": 1.0}, {"offset": 2.0}]}) == ["mass_sweep.offset"]
