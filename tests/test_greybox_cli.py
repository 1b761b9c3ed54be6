"""The grey-box fit from the command line: started 2-2.5x off with the dead zone free, its
evaluation budget and starts, and an unconverged fit that says so and exits 1."""

import json
from pathlib import Path

import pytest

from tlw.identified_designs import _greybox_start
from tlw.identify.greybox_params import unit_key
from tlw.plant.params import load_params, params_to_dict

DATA = Path(__file__).resolve().parents[1] / "data"
FILES = [DATA / f"{s}_payload0kg.csv" for s in ("step", "multisine", "prbs")]
FREE = "extend,retract,capacity,dead_zone_V"



@pytest.fixture(scope="module")
def start_file(tmp_path_factory):
    """A parameter file 2-2.5x off the truth: valve edges, capacities and the dead zone (0.6 V)."""
    params = _greybox_start(load_params()).replace("valve", dead_zone_V=0.6)
    lines = []
    for section, values in params_to_dict(params).items():
        if isinstance(values, dict):
            lines.append(f"[{section}]")
            lines += [f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v!r}" for k, v in values.items()]
    path = tmp_path_factory.mktemp("gb") / "start.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_fit_from_a_start_off_by_2_to_2_5x_converges_to_the_truth(cli, tmp_path, start_file):
    code, out, err = cli("identify", *FILES, "--model", "greybox", "--free", FREE,
                         "--params", start_file, "--out", tmp_path / "gb.json", "--json")
    assert code == 0, err
    figures = json.loads(out)["figures"]
    truth = load_params()
    assert figures["converged"]
    est, se = figures["estimates"], figures["std_errors"]
    for name, value in (("extend", truth.valve.open_resistance_1_Pa_s2_per_m6),
                        ("retract", truth.valve.open_resistance_2_Pa_s2_per_m6),
                        ("capacity", truth.chambers.capacity_1_m3_per_Pa),
                        ("dead_zone_V", truth.valve.dead_zone_V)):
        # The records' noise is small: the truth within 5 standard errors and 1e-4 relative.
        key = unit_key(name)
        assert est[key] == pytest.approx(value, rel=1e-4), name
        assert abs(est[key] - value) < 5 * se[key] + 1e-9 * abs(value), name
    # Beside the model, per record: the fitted plant's free run against the measurement, and its
    # stroke residuals (fit in simulation near 100 % at the truth).
    for k in (1, 2):
        for kind in ("compare", "residuals"):
            assert (tmp_path / f"gb.{kind}.{k}.png").stat().st_size > 10_000


def test_an_unconverged_fit_exits_1_and_is_marked(cli, tmp_path, start_file):
    out_file = tmp_path / "gb.json"
    code, out, err = cli("identify", *FILES, "--model", "greybox", "--free", FREE,
                         "--params", start_file, "--max-evaluations", "2", "--out", out_file)
    assert code == 1, err
    assert out.splitlines()[0].startswith("NOT CONVERGED within 2 evaluations")
    content = json.loads(out_file.read_text())
    assert content["settings"]["converged"] is False and content["figures"]["std_errors"] is None
    code, _, err = cli("design", "--controller", "pi", "--model", out_file, "--out", tmp_path / "d")
    assert code == 2 and "did not converge" in err
    code, _, err = cli("report", "--model", out_file, "--controllers", "pi", "--out", tmp_path / "r")
    assert code == 2 and "unconverged" in err


@pytest.mark.parametrize("flag", ["--max-evaluations", "--starts"])
def test_budget_options_are_checked(cli, tmp_path, flag):
    code, _, err = cli("identify", FILES[0], "--model", "greybox", "--free", "extend",
                       flag, "0", "--out", tmp_path / "gb.json")
    assert code == 2 and flag in err
