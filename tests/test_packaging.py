"""An installed wheel imports and runs: the package-dir mapping and the package data hold."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_installs_and_runs(tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(ROOT)],
                   check=True, capture_output=True)
    (wheel,) = wheels.glob("tlw_workbench-*.whl")
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True)
    # The dependencies come from this environment; tlw itself only from the wheel's folder
    # (run outside the source tree, whose tlw/ would come first on sys.path).
    env = dict(os.environ, PYTHONPATH=str(target))
    where = subprocess.run([sys.executable, "-c", "import tlw.plant, tlw.cli; print(tlw.plant.__file__)"],
                           env=env, cwd=tmp_path, capture_output=True, text=True, check=True).stdout
    assert where.startswith(str(target))
    script = target / "bin" / "tlw"
    done = subprocess.run([sys.executable, str(script), "--help"], env=env, cwd=tmp_path,
                          capture_output=True, text=True)
    assert done.returncode == 0 and "usage: tlw" in done.stdout
    done = subprocess.run([sys.executable, str(script), "kinematics", "--stroke", "2.0", "--json"],
                          env=env, cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["r_D"] > 0          # paper.toml shipped as package data
