"""tlw report: a pipeline gate (exit 1 when the specification fails, failed verdicts included),
outputs (the worst run of each controller as a stand-data CSV), bad input."""

import json

import pandas as pd

from tlw.cli import main
from tlw.plant.standdata import read_stand_csv
from tlw.report.verdicts import FAILURE_KINDS
from tlw.report.worst import WORST_COLUMNS
from tlw.plant.key_names import unitless_keys

STUDY = """
controllers = ["pi", "lqr"]
n_montecarlo = 1
seed = 3
[scenario]
duration_s = 1.5
until_settled = false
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
    lax.write_text("[limits]\nmax_overshoot_percent = 1000.0\n")
    every = '", "'.join(FAILURE_KINDS)
    lenient = tmp_path / "lenient.toml"
    lenient.write_text(f'allowed_verdicts = ["{every}"]\n[limits]\nmax_overshoot_percent = 1000.0\n')
    work = tmp_path / "runs"          # one study, three specifications: the runs are reused
    code, out, err = run(capsys, "report", "--study", study, "--spec", strict, "--out",
                         tmp_path / "a", "--workdir", work, "--json")
    assert code == 1, err                       # a 1 nm offset limit fails: the gate closes
    summary = json.loads(out)
    assert summary["runs"] == 2 * (1 + 2 + 2 + 1) and not summary["passed"]
    html = (tmp_path / "a" / "report.html").read_text()
    assert "FAIL" in html and "data:image/png;base64," in html
    # A 1.4 s run after the step (not run on until settled) does not settle every loop (the
    # PI takes about 20 s): the verdicts fail the
    # specification even where the limits pass, and the report lists every failed run.
    code, out, _ = run(capsys, "report", "--study", study, "--spec", lax, "--out",
                       tmp_path / "b", "--workdir", work, "--json")
    runs = pd.read_csv(tmp_path / "b" / "runs.csv")
    n_bad = int((~runs["verdict_passed"].astype(bool)).sum())
    assert n_bad > 0 and code == 1 and not json.loads(out)["passed"]
    spec = json.loads((tmp_path / "b" / "spec.json").read_text())
    failed = [r for r in spec["table"] if not r["passed"]]
    assert len(failed) == n_bad and all(r["failed_limits"].startswith("verdict ") for r in failed)
    data = json.loads((tmp_path / "b" / "runs.json").read_text())
    assert unitless_keys(data) == [] and unitless_keys(spec) == []
    assert len(data["failures"]) == n_bad
    assert sum(v["n_failed"] for v in data["verdicts"]) == n_bad
    html = (tmp_path / "b" / "report.html").read_text()
    assert f"Failed runs ({n_bad} of {len(runs)})" in html
    # Allowing every failure kind explicitly opens the gate again.
    code, out, _ = run(capsys, "report", "--study", study, "--spec", lenient, "--out",
                       tmp_path / "c", "--workdir", work, "--json")
    assert code == 0 and json.loads(out)["passed"]
    # Same seed, same numbers.
    a = (tmp_path / "a" / "runs.csv").read_text()
    b = (tmp_path / "b" / "runs.csv").read_text()
    assert a == b
    # The worst run of each controller, as a stand-data record with the reference.
    for name in ("pi", "lqr"):
        rec = read_stand_csv(tmp_path / "c" / f"{name}_worst.csv")
        assert rec.columns == WORST_COLUMNS
        assert rec.metadata["scenario_id"] == data["worst"][name][0]
        assert rec.metadata["controller"] == name and rec.metadata["reproduced"] is True
        row = runs[(runs["controller"] == name) & (runs["scenario_id"] == rec.metadata["scenario_id"])]
        assert rec.metadata["status"] == row["status"].iloc[0]


def test_bad_report_input(capsys, tmp_path):
    code, _, err = run(capsys, "report", "--controllers", "pi,telepathy", "--out", tmp_path)
    assert code == 2 and "telepathy" in err and "Traceback" not in err
    bad = tmp_path / "bad.toml"
    bad.write_text("[limits]\nmax_happiness = 1\n")
    code, _, err = run(capsys, "report", "--spec", bad, "--out", tmp_path / "c")
    assert code == 2 and "max_happiness" in err
