"""The tlw command line, through its entry point: outputs, JSON, and bad input."""

import json
from importlib import resources
import math
import subprocess
import sys

import pytest

from tlw.cli import main
from tlw.plant import load_params
from tlw.plant.kinematics import solve_kinematics
from tlw.plant.standdata import read_stand_csv


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_help_runs_as_a_program():
    done = subprocess.run([sys.executable, "-m", "tlw.cli", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "simulate" in done.stdout and "examples:" in done.stdout


def test_kinematics_json(capsys):
    code, out, _ = run(capsys, "kinematics", "--stroke", "2.0", "--stroke-rate", "0.29",
                       "--stroke-accel", "0.1", "--json")
    assert code == 0
    data = json.loads(out)
    for key in ("x_D_m", "y_D_m", "r_D_m", "v_D_m_per_s", "a_D_m_per_s2", "alpha1_rad",
                "alpha3_rad", "omega3_rad_per_s", "epsilon3_rad_per_s2"):
        assert key in data and math.isfinite(data[key])
    k = solve_kinematics(load_params().geometry, 2.0, 0.29, 0.1)
    assert data["x_D_m"] == pytest.approx(float(k.x_D))
    assert data["omega3_rad_per_s"] == pytest.approx(float(k.omega3))


def test_kinematics_starts_without_numpy():
    """`tlw kinematics`, `--help` and `--version` compute in plain floats: numpy's import alone
    costs more CPU than their start-up may (the CPU figures are in the startup benchmark)."""
    probe = ("import sys, contextlib, io\n"
             "from tlw.cli import main\n"
             "for argv in (['kinematics', '--stroke', '2.0', '--json'], ['--version'], ['--help']):\n"
             "    with contextlib.redirect_stdout(io.StringIO()):\n"
             "        try:\n"
             "            main(argv)\n"
             "        except SystemExit:\n"
             "            pass\n"
             "print(sorted(m for m in ('numpy', 'scipy', 'pandas', 'matplotlib', 'control', 'numba')\n"
             "             if m in sys.modules))\n")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_kinematics_other_params_file(capsys, tmp_path):
    text = (resources.files("tlw.plant") / "paper.toml").read_text()
    path = tmp_path / "long.toml"
    path.write_text(text.replace("l_cd_m = 5.0", "l_cd_m = 6.0"))
    _, out5, _ = run(capsys, "kinematics", "--stroke", "2.0", "--json")
    _, out6, _ = run(capsys, "kinematics", "--stroke", "2.0", "--json", "--params", str(path))
    assert json.loads(out6)["r_D_m"] != json.loads(out5)["r_D_m"]


@pytest.mark.parametrize("argv, message", [
    (["kinematics", "--stroke", "9"], "stroke"),
    (["kinematics", "--stroke", "nan"], "finite"),
    (["kinematics", "--stroke", "2", "--params", "/nonexistent.toml"], "not found"),
    (["simulate", "--signal", "chirp", "--duration", "1", "--out", "OUT"], "chirp"),
    (["simulate", "--signal", "prbs", "--duration", "-1", "--out", "OUT"], "duration"),
    (["simulate", "--signal", "step", "--duration", "1", "--amplitude", "50", "--out", "OUT"], "command"),
    (["simulate", "--signal", "step", "--duration", "1", "--out", "/proc/nope/run.csv"], ""),
])
def test_bad_input_is_one_line_exit_2(capsys, tmp_path, argv, message):
    argv = [str(tmp_path / "run.csv") if a == "OUT" else a for a in argv]
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and "Traceback" not in err and message in err


def test_usage_error_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--duration", "1"])
    assert exc.value.code == 2


def test_simulate_writes_stand_data_and_plot(capsys, tmp_path):
    out = tmp_path / "prbs.csv"
    code, stdout, _ = run(capsys, "simulate", "--signal", "prbs", "--duration", "2", "--seed", "4",
                          "--load-mass", "100", "--out", str(out), "--json")
    assert code == 0
    summary = json.loads(stdout)
    assert out.exists() and out.with_suffix(".png").exists()
    data = read_stand_csv(out)
    assert len(data.frame) == summary["samples"] == 2000
    assert data.metadata["signal"] == "prbs" and data.metadata["load"]["payload_kg"] == 100.0
    # No overwrite without --force; nothing changes on refusal.
    before = out.read_bytes()
    code, _, err = run(capsys, "simulate", "--signal", "prbs", "--duration", "2", "--out", str(out))
    assert code == 2 and "--force" in err and out.read_bytes() == before
    code, _, _ = run(capsys, "simulate", "--signal", "prbs", "--duration", "2", "--seed", "5",
                     "--out", str(out), "--force")
    assert code == 0 and out.read_bytes() != before


def test_same_seed_same_file(capsys, tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    for path in (a, b):
        assert run(capsys, "simulate", "--signal", "multisine", "--duration", "1", "--seed", "3",
                   "--out", str(path))[0] == 0
    fa, fb = read_stand_csv(a).frame, read_stand_csv(b).frame
    assert fa.equals(fb)


def test_figure_commands(capsys, tmp_path):
    code, out, _ = run(capsys, "fig3", "--out", str(tmp_path / "f3"), "--json")
    assert code == 0 and json.loads(out)["traverse_time_s"] == pytest.approx(1.2 / (0.33e-3 / 1.14e-3))
    for name in ("fig3.png", "fig3.csv", "fig3.json"):
        assert (tmp_path / "f3" / name).stat().st_size > 0
    code, out, _ = run(capsys, "fig56", "--out", str(tmp_path / "f56"), "--json")
    assert code == 0
    figures = json.loads(out)["figures"]
    assert figures["peak_piston_velocity_m_per_s"] > 0
    for name in ("fig5.png", "fig6.png", "fig56.csv", "fig56.json"):
        assert (tmp_path / "f56" / name).stat().st_size > 0


def test_linearise_json(capsys):
    code, out, _ = run(capsys, "linearise", "--stroke", "2.0", "--command", "1.0", "--json")
    data = json.loads(out)
    assert code == 0 and len(data["A"]) == 4 and data["states"][0] == "stroke_m"
    assert all(p[0] < 1.0 for p in data["poles_rad_per_s"])     # stable but for the integrator (~0)


def test_version(capsys):
    import tlw
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"tlw {tlw.__version__}"


def test_a_stroke_outside_the_cylinder_is_refused_with_its_range(capsys):
    assert main(["kinematics", "--stroke", "5.0"]) == 2
    err = capsys.readouterr().err
    assert "--stroke: expected a stroke in [1.4, 2.6] m" in err and "got 5" in err


@pytest.mark.parametrize("argv, hint", [
    (["identify", "data.csv", "--modle", "arx"], "unrecognized flag --modle; did you mean --model"),
    (["report", "--controler", "pi"], "unrecognized flag --controler; did you mean --controllers"),
    (["design", "--controller", "pi", "--xyzzy"], "unrecognized flag --xyzzy; see tlw design --help"),
])
def test_misspelled_flags_get_a_suggestion(capsys, argv, hint):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert hint in err and "usage:" not in err
