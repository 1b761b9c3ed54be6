"""Bad input, faults and interruption at the command line: each ends in one line on stderr
("tlw <command>: error: ..."), exit status 2, and nothing overwritten, half-written or left
running."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tlw.plant.atomic import remove_stale_temporaries, temporary_name_pid
from tlw.report.errors import StudyError
from tlw.report.runner_pool import connect_scheduler

DATA = Path(__file__).resolve().parents[1] / "data"
PRBS = DATA / "prbs_payload0kg.csv"


def one_error(result, command, *fragments):
    """Exit 2 and exactly one line on stderr naming the command and each fragment."""
    code, _, err = result
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"tlw {command}: error: "), err
    for fragment in fragments:
        assert fragment in lines[0], err
    return lines[0]


def listing(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# --- outputs that would collide or do not match what is written ----------------------------------

def test_simulate_out_with_the_plots_suffix_is_refused(cli, tmp_path):
    out = tmp_path / "run.png"
    one_error(cli("simulate", "--signal", "step", "--duration", "1", "--out", out, "--force"),
              "simulate", "ending in .csv")
    assert listing(tmp_path) == []


def test_simulate_with_an_existing_plot_writes_no_csv(cli, tmp_path):
    (tmp_path / "run.png").write_bytes(b"old plot")
    one_error(cli("simulate", "--signal", "step", "--duration", "0.05", "--out", tmp_path / "run.csv"),
              "simulate", "run.png exists")
    assert listing(tmp_path) == ["run.png"] and (tmp_path / "run.png").read_bytes() == b"old plot"


@pytest.mark.parametrize("command, out, fragment", [
    (["experiment"], "rec.txt", "ending in .csv"),
    (["identify", str(PRBS), "--model", "arx"], ".", "ending in .json"),
    (["identify", str(PRBS), "--model", "arx"], "model.csv", "ending in .json"),
])
def test_out_file_suffix_must_match_what_is_written(cli, tmp_path, command, out, fragment):
    one_error(cli(*command, "--out", tmp_path / out if out != "." else out), command[0], fragment)


def test_out_directory_that_is_a_file(cli, tmp_path):
    (tmp_path / "afile").write_text("keep")
    one_error(cli("fig3", "--out", tmp_path / "afile"), "fig3", "is a file, not a directory")
    one_error(cli("fig56", "--out", tmp_path / "afile" / "sub"), "fig56", "is a file")
    assert (tmp_path / "afile").read_text() == "keep"


def test_out_file_that_is_a_directory(cli, tmp_path):
    (tmp_path / "m.json").mkdir()
    one_error(cli("identify", PRBS, "--model", "arx", "--out", tmp_path / "m.json"), "identify",
              "it is a directory")


def test_unwritable_output_directory(cli, tmp_path, monkeypatch):
    # The check itself (tests may run as root, who may write anywhere).
    from tlw import cli as cli_module
    monkeypatch.setattr(cli_module.os, "access", lambda path, mode: Path(path) != tmp_path)
    one_error(cli("simulate", "--signal", "step", "--duration", "1", "--out", tmp_path / "r.csv"),
              "simulate", "is not writable")
    one_error(cli("fig3", "--out", tmp_path / "sub"), "fig3", "is not writable")
    assert listing(tmp_path) == []


def test_out_directory_that_cannot_be_created(cli):
    one_error(cli("fig3", "--out", "/proc/tlw-no-such-output"), "fig3", "cannot create directory")


# --- sizes that cannot fit -------------------------------------------------------------------------

@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--signal", "step", "--duration", "1e9", "--out", "big.csv"], "10,000,000 samples"),
    (["simulate", "--signal", "step", "--duration", "1", "--sample-rate", "1e12", "--out", "big.csv"],
     "--duration/--sample-rate"),
    (["experiment", "--period", "1e9", "--out", "big.csv"], "--period/--periods"),
])
def test_records_too_long_are_refused_up_front(cli, tmp_path, monkeypatch, argv, fragment):
    monkeypatch.chdir(tmp_path)
    one_error(cli(*argv), argv[0], fragment)
    assert listing(tmp_path) == []


def test_monte_carlo_and_grid_beyond_the_limit(cli, tmp_path):
    one_error(cli("report", "--montecarlo", "1000000000", "--out", tmp_path / "r"), "report",
              "100,000", "n_montecarlo 1,000,000,000")
    study = tmp_path / "grid.toml"
    study.write_text("[grid]\nmass_factor = 200000000\n")
    one_error(cli("report", "--study", study, "--out", tmp_path / "r"), "report", "grid 200,000,000")
    assert not (tmp_path / "r").exists()


def test_model_order_beyond_the_limit(cli, tmp_path):
    for model, order in (("tf", "3000,2"), ("ss", "3000"), ("arx", "3000,3000,1")):
        one_error(cli("identify", PRBS, "--model", model, "--order", order,
                      "--out", tmp_path / "m.json"), "identify", "at most 100")
    assert listing(tmp_path) == []


def test_endless_and_oversized_inputs(cli, tmp_path):
    one_error(cli("identify", "/dev/zero", "--model", "arx", "--out", tmp_path / "m.json"),
              "identify", "expected a regular file")
    one_error(cli("report", "--study", "/dev/zero", "--out", tmp_path / "r"), "report", "regular file")
    big_csv = tmp_path / "big.csv"
    with open(big_csv, "wb") as f:              # sparse: costs no disk
        f.truncate((1 << 30) + 1)
    one_error(cli("identify", big_csv, "--model", "arx", "--out", tmp_path / "m.json"),
              "identify", "larger than the 1 GiB")
    big_toml = tmp_path / "big.toml"
    with open(big_toml, "wb") as f:
        f.truncate(5 << 20)
    one_error(cli("report", "--spec", big_toml, "--out", tmp_path / "r"), "report", "larger than")


# --- the Dask scheduler ----------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address", ["foo bar", "127.0.0.1:8786", "tcp://host", "tcp://h:99999"])
def test_malformed_scheduler_address(cli, tmp_path, address):
    one_error(cli("report", "--scheduler", address, "--out", tmp_path / "r"), "report",
              "expected an address tcp://HOST:PORT")


def test_closed_scheduler_port(cli, tmp_path):
    one_error(cli("report", "--scheduler", f"tcp://127.0.0.1:{_free_port()}", "--out", tmp_path / "r"),
              "report", "cannot connect")


def test_a_port_that_is_not_a_scheduler_times_out():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    held = []
    thread = threading.Thread(target=lambda: held.append(server.accept()), daemon=True)
    thread.start()
    try:
        with pytest.raises(StudyError, match="did not answer as a Dask scheduler within 0.5 s"):
            connect_scheduler(f"tcp://127.0.0.1:{server.getsockname()[1]}", timeout_s=0.5)
    finally:
        for conn, _ in held:
            conn.close()
        server.close()


# --- interruption: no process left, no temporary file ---------------------------------------------

def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return found


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    return "\nState:\tZ" not in status


def _wait_until(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return predicate()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc for the workers")
def test_sigterm_stops_report_and_its_workers(tmp_path):
    study = tmp_path / "study.toml"
    study.write_text('controllers = ["pi"]\nn_montecarlo = 60\n[grid]\n[ranges]\n'
                     'mass_factor = [0.5, 2.0]\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "tlw.cli", "report", "--study", str(study),
                             "--out", str(out), "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert _wait_until(lambda: len(_children(proc.pid)) >= 2 and
                           any((out / "runs").glob("*.json")), 120), "the workers never started"
        workers = _children(proc.pid)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 143
    assert err.strip().splitlines()[-1] == "tlw report: terminated"
    assert "Traceback" not in err
    assert _wait_until(lambda: not any(_alive(w) for w in workers), 10)
    assert not [p for p in (out / "runs").iterdir() if p.name.endswith(".tmp")]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc for the workers")
def test_workers_die_with_a_killed_parent():
    script = ("import os, time\n"
              "from concurrent.futures import ProcessPoolExecutor\n"
              "from tlw.report.workers import die_with_parent\n"
              "pool = ProcessPoolExecutor(2, initializer=die_with_parent, initargs=(os.getpid(),))\n"
              "futures = [pool.submit(time.sleep, 60) for _ in range(2)]\n"
              "time.sleep(1.0)\n"
              "print(' '.join(str(p) for p in pool._processes), flush=True)\n"
              "time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        workers = [int(p) for p in proc.stdout.readline().split()]
        assert len(workers) == 2 and all(_alive(w) for w in workers)
        proc.kill()
        proc.wait(10)
        assert _wait_until(lambda: not any(_alive(w) for w in workers), 10)
    finally:
        proc.kill()
        proc.stdout.close()


def test_stale_temporary_files_of_a_killed_run_are_removed(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    stale = tmp_path / f".pi__mc-000.json.tlw{dead}.abc123.tmp"
    mine = tmp_path / f".pi__mc-001.json.tlw{os.getpid()}.def456.tmp"
    other = tmp_path / ".notes.tmp"
    for p in (stale, mine, other):
        p.write_text("{")
    assert temporary_name_pid(stale.name) == int(dead)
    assert remove_stale_temporaries(tmp_path) == [stale]
    assert listing(tmp_path) == sorted([mine.name, other.name])


# --- input that used to end in a traceback ---------------------------------------------------------

def test_deeply_nested_toml_and_json(cli, tmp_path):
    deep_toml = tmp_path / "deep.toml"
    deep_toml.write_text("a = " + "[" * 100_000 + "]" * 100_000 + "\n")
    one_error(cli("report", "--study", deep_toml, "--out", tmp_path / "r"), "report", "nested too deeply")
    one_error(cli("report", "--spec", deep_toml, "--out", tmp_path / "r"), "report", "nested too deeply")
    deep_json = tmp_path / "deep.json"
    deep_json.write_text("[" * 100_000 + "]" * 100_000)
    one_error(cli("design", "--controller", "pi", "--model", deep_json, "--out", tmp_path / "d"),
              "design", "nested too deeply")


def test_binary_study_and_spec(cli, tmp_path):
    binary = tmp_path / "bin.toml"
    binary.write_bytes(bytes(range(128, 256)) * 4)
    one_error(cli("report", "--study", binary, "--out", tmp_path / "r"), "report", "UTF-8")
    one_error(cli("report", "--spec", binary, "--out", tmp_path / "r"), "report", "UTF-8")


@pytest.mark.parametrize("text, fragment", [
    ('[ranges]\nmass_factor = 5\n', "ranges.mass_factor: expected [lo, hi], got 5"),
    ('[scenario]\ninitial_stroke_m = "middle"\n', "scenario.initial_stroke_m: expected a number"),
    ('[scenario]\nnoise = 1\n', "scenario.noise: expected true or false"),
])
def test_wrong_types_in_a_study(cli, tmp_path, text, fragment):
    study = tmp_path / "study.toml"
    study.write_text(text)
    one_error(cli("report", "--study", study, "--out", tmp_path / "r"), "report", fragment)


def _model_file(path: Path, num, den) -> Path:
    text = json.dumps({"format": "tlw-model", "version": 1, "kind": "tf", "dt_s": 0.001,
                       "signals": {"inputs": ["command_V"], "outputs": ["stroke_m"]},
                       "system": {"type": "tf", "num": "NUM", "den": den, "dt": 0.001}})
    path.write_text(text.replace('"NUM"', num))
    return path


@pytest.mark.parametrize("num, fragment", [
    ("[NaN]", "system.num[0]: expected a finite number, got nan"),
    ("[1, Infinity]", "system.num[1]: expected a finite number, got inf"),
    ("[]", "system.num: expected numbers, got an empty list"),
    ("[1, 2, 3]", "is not proper"),
    ("[1]", "order 3000 is more than the 200"),
])
def test_bad_coefficients_in_a_model_file(cli, tmp_path, num, fragment):
    den = [1.0] + [0.0] * 3000 if "3000" in fragment else [1, -0.9]
    path = _model_file(tmp_path / "m.json", num, den)
    one_error(cli("design", "--controller", "pi", "--model", path, "--out", tmp_path / "d"),
              "design", fragment)
    assert not (tmp_path / "d").exists()


def test_broken_pipe_exits_quietly(cli, monkeypatch):
    class Closed:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(sys, "stdout", Closed())
    code, _, err = cli("linearise", "--stroke", "2")
    assert code == 141 and err == ""


# --- input that used to be accepted ----------------------------------------------------------------

@pytest.mark.parametrize("argv", [["linearise", "--stroke", "2", "--command", "1e9"],
                                  ["fig56", "--out", "OUT", "--command", "1e9"]])
def test_command_beyond_the_valves_limit(cli, tmp_path, argv):
    argv = [str(tmp_path / "f56") if a == "OUT" else a for a in argv]
    one_error(cli(*argv), argv[0], "--command", "+-10 V", "command_max_V")
    assert not (tmp_path / "f56").exists()


def test_quoted_numbers_in_stand_data(cli, tmp_path):
    lines = PRBS.read_text().splitlines(keepends=True)[:400]
    first = lines[3].split(",")
    lines[3] = ",".join([f'"{first[0]}"', *first[1:]])
    path = tmp_path / "quoted.csv"
    path.write_text("".join(lines))
    one_error(cli("identify", path, "--model", "arx", "--out", tmp_path / "m.json"), "identify",
              "line 4 column 'time_s'", "quoted")


def test_design_sample_time_out_of_range(cli, tmp_path):
    one_error(cli("design", "--controller", "pi", "--sample-time", "1e9", "--out", tmp_path / "d"),
              "design", "--sample-time", "0.1 s")


def test_plain_csv_points_to_the_mapping_option(cli, tmp_path):
    path = tmp_path / "plain.csv"
    path.write_text("time,u,y\n0,1,2\n0.001,1,2\n")
    one_error(cli("identify", path, "--model", "arx", "--out", tmp_path / "m.json"), "identify",
              "--mapping")


def test_errors_of_several_lines_become_one(cli, monkeypatch):
    from tlw import cli as cli_module
    from tlw.plant.errors import TlwError

    def fail(args):
        raise TlwError("first part\n  second part\n")

    monkeypatch.setitem(cli_module._COMMANDS, "kinematics", fail)
    line = one_error(cli("kinematics", "--stroke", "2"), "kinematics")
    assert line.endswith("first part; second part")
