"""The installed package: a wheel imports and runs (the package-dir mapping and the package
data hold); the README's two set-up commands work in either order in one environment; the
README's Python snippets run from the repository root whichever way tlw was installed."""

import json
import os
import re
import site
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
COMPILE_ONE = ("import tlw.plant.hydraulics as h, numba; h.reg_root(1.0, 2.0); "
               "print(numba.config.CACHE_DIR)")


def _run(args, **kwargs):
    done = subprocess.run([str(a) for a in args], capture_output=True, text=True, **kwargs)
    assert done.returncode == 0, f"{args}: {done.stderr[-2000:]}"
    return done.stdout


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    wheels = tmp_path_factory.mktemp("wheels")
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
          wheels, ROOT])
    (found,) = wheels.glob("tlw_workbench-*.whl")
    return found


def test_wheel_installs_and_runs(wheel, tmp_path):
    target = tmp_path / "site"
    _run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", target, wheel])
    # The dependencies come from this environment; tlw itself only from the wheel's folder.
    env = dict(os.environ, PYTHONPATH=str(target))
    where = _run([sys.executable, "-c", "import tlw.plant, tlw.cli; print(tlw.plant.__file__)"],
                 env=env, cwd=tmp_path)
    assert where.startswith(str(target))
    script = target / "bin" / "tlw"
    assert "usage: tlw" in _run([sys.executable, script, "--help"], env=env, cwd=tmp_path)
    out = _run([sys.executable, script, "kinematics", "--stroke", "2.0", "--json"], env=env, cwd=tmp_path)
    assert json.loads(out)["r_D_m"] > 0          # paper.toml shipped as package data


def _readme_snippets() -> list[str]:
    """The README's indented Python blocks (those that import tlw)."""
    blocks = re.findall(r"\n\n((?:    .*\n|\n)+)", (ROOT / "README.md").read_text())
    code = [textwrap.dedent(b) for b in blocks]
    return [c for c in code if re.match(r"\s*(from tlw|import tlw)", c)]


def test_readme_has_python_snippets():
    assert _readme_snippets(), "no Python block found in the README"


@pytest.mark.parametrize("install", ["editable", "wheel"])
def test_readme_snippets_run_from_the_repository_root(install, wheel, tmp_path):
    env = dict(os.environ)
    if install == "wheel":
        target = tmp_path / "site"
        _run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", target, wheel])
        env["PYTHONPATH"] = str(target)
    for snippet in _readme_snippets():
        probe = snippet + "\nimport tlw\nprint('TLW_AT', tlw.__file__)\n"
        out = _run([sys.executable, "-c", probe], env=env, cwd=ROOT)
        where = out.rsplit("TLW_AT ", 1)[1].strip()
        if install == "wheel":
            assert where.startswith(str(tmp_path)), where


def _bare_venv(path: Path) -> Path:
    """A venv without pip that sees this environment's dependencies but not its tlw (a path
    line in a .pth file adds the folder; the editable install's own .pth there is not run)."""
    _run([sys.executable, "-m", "venv", "--without-pip", path])
    python = path / "bin" / "python"
    own_site = _run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).strip()
    Path(own_site, "deps.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return python


def test_the_two_set_up_commands_work_in_either_order(wheel, tmp_path):
    """``pip install .`` then ``pip install -e .`` in one environment, and back: compiled
    caches go to the per-user cache folder, so uninstalling leaves no tlw folder behind to
    shadow the next installation."""
    python = _bare_venv(tmp_path / "venv")
    purelib = Path(_run([python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).strip())
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path / "cache"))
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("PYTHONPATH", None)
    pip = [sys.executable, "-m", "pip", "--python", python]

    def works():
        cache = _run([python, "-c", COMPILE_ONE], env=env, cwd=tmp_path).strip()
        assert cache.startswith(str(tmp_path / "cache")), cache
        out = _run([python, "-m", "tlw.cli", "kinematics", "--stroke", "2.0", "--json"], env=env,
                   cwd=tmp_path)
        assert json.loads(out)["r_D_m"] > 0
        assert not list(purelib.glob("tlw/**/*.nb[ic]")), "compiled cache inside the package"

    def uninstall():
        _run(pip + ["uninstall", "-y", "-q", "tlw-workbench"])
        assert not (purelib / "tlw").exists(), "uninstall left a tlw folder behind"

    _run(pip + ["install", "--no-deps", "-q", wheel])                 # pip install .
    works()
    uninstall()
    _run(pip + ["install", "--no-deps", "-q", "-e", ROOT])            # then pip install -e .
    works()
    uninstall()
    _run(pip + ["install", "--no-deps", "-q", wheel])                 # and back
    works()
