"""tlw report: a pipeline gate (exit 1 when the specification fails), outputs, bad input."""

import json

from tlw.cli import main

STUDY = """
controllers = ["pi", "lqr"]
n_montecarlo = 1
seed = 3
[scenario]
duration_s = 1.5
step_m = 0.01
step_time_s = 0.1
[ranges]
mass_factor = [0.8, 1.5]
[grid]
mass_factor = 2
"""


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_gate_and_outputs(capsys, tmp_path):
    study = tmp_path / "study.toml"
    study.write_text(STUDY)
    strict = tmp_path / "strict.toml"
    strict.write_text("[limits]\nmax_abs_offset_m = 1e-9\n")
    lax = tmp_path / "lax.toml"
    lax.write_text("[limits]\nmax_overshoot_pct = 1000.0\n")
    code, out, err = run(capsys, "report", "--study", study, "--spec", strict, "--out", tmp_path / "a", "--json")
    assert code == 1, err                       # a 1 nm offset limit fails: the gate closes
    summary = json.loads(out)
    assert summary["runs"] == 2 * (1 + 2 + 2 + 1) and not summary["passed"]
    html = (tmp_path / "a" / "report.html").read_text()
    assert "FAIL" in html and "data:image/png;base64," in html
    code, out, _ = run(capsys, "report", "--study", study, "--spec", lax, "--out", tmp_path / "b", "--json")
    assert code == 0 and json.loads(out)["passed"]
    # Same seed, same numbers.
    a = (tmp_path / "a" / "runs.csv").read_text()
    b = (tmp_path / "b" / "runs.csv").read_text()
    assert a == b


def test_bad_report_input(capsys, tmp_path):
    code, _, err = run(capsys, "report", "--controllers", "pi,telepathy", "--out", tmp_path)
    assert code == 2 and "telepathy" in err and "Traceback" not in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[limits]\nmax_happiness = 1\n")
    code, _, err = run(capsys, "report", "--spec", bad, "--out", tmp_path / "c")
    assert code == 2 and "max_happiness" in err
