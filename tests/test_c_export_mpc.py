"""The catalogue's MPC exported as C99 (tlw.export.c_mpc) against the Python controller.

Two independent implementations agreeing: closed-loop runs on the nonlinear plant (10 s at
1 kHz, 10,000 samples each) are recorded with the runner -- the evaluation's 10 mm step, the
same step at the load sweep's heaviest mass (2x), a step onto the lower stroke limit (the
soft stroke rows active) and a -6000 N force step (the voltage limit active) -- and their
references and measurements are replayed through the Python MPC (reset, then ``step``) and
the compiled C ``step``: the commands agree to 1e-6 V, the status, the active set and the
solver's iterations (both warm-started from the last sample's working set) at every sample.
Then the C controller, called through ctypes, runs in the runner's loop in place of
the Python one and reproduces its run. The C is compiled with ``cc -std=c99 -O2 -Wall -Wextra
-Werror -pedantic``; without a C compiler the checks are skipped.
"""

import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest

from tlw.design.base import Controller
from tlw.design.catalogue import build_controller
from tlw.design.mpc import MPC
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.export.c_mpc import FLOAT_ERROR, MPCExportError, write_mpc_c
from tlw.export.provenance import Provenance
from tlw.plant import load_params
from tlw.plant.atomic import OutputExistsError

CC = shutil.which("cc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc) on PATH")
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-shared", "-fPIC"]

PARAMS = load_params()
DM = design_model_from_plant(PARAMS)
STATUS = ("unconstrained", "solved", "primal infeasible", "maximum iterations reached")
TOL_V = 1e-6       # the same law in another language: rounding only (measured <= 2e-8 V)


class CLib:
    """One compiled export, its functions typed for ctypes, and one state."""

    def __init__(self, so_path, name: str):
        lib = ctypes.CDLL(str(so_path))
        self.name = name
        self._f = {}
        for fn, res, args in (("step", ctypes.c_double, [ctypes.c_void_p] + [ctypes.c_double] * 4),
                              ("reset", None, [ctypes.c_void_p]), ("init", None, [ctypes.c_void_p]),
                              ("last_status", ctypes.c_int, [ctypes.c_void_p]),
                              ("last_fallback", ctypes.c_int, [ctypes.c_void_p]),
                              ("last_iterations", ctypes.c_int, [ctypes.c_void_p]),
                              ("state_bytes", ctypes.c_int, []),
                              ("active_set", ctypes.c_int,
                               [ctypes.c_void_p, ctypes.POINTER(ctypes.c_int), ctypes.c_int])):
            f = getattr(lib, f"{name}_{fn}")
            f.restype, f.argtypes = res, args
            self._f[fn] = f
        text = ctypes.c_char.in_dll(lib, f"{name}_provenance")       # a char array
        self.provenance = ctypes.string_at(ctypes.addressof(text)).decode()
        self.state = ctypes.create_string_buffer(self._f["state_bytes"]())
        self._out = (ctypes.c_int * 64)()
        self._f["init"](self.state)

    def reset(self):
        self._f["reset"](self.state)

    def step(self, reference_m, measured) -> float:
        return self._f["step"](self.state, reference_m, *measured)

    def status(self) -> str:
        code, fallback = self._f["last_status"](self.state), self._f["last_fallback"](self.state)
        status = STATUS[code]
        return status if not fallback else f"fallback ({status}): " + (
            "shifted plan" if fallback == 1 else "clipped LQ")

    def active_set(self) -> tuple[int, ...]:
        n = self._f["active_set"](self.state, self._out, 64)
        return tuple(self._out[:n])

    def iterations(self) -> int:
        return self._f["last_iterations"](self.state)


class CMPC(Controller):
    """The C export as a Controller, so that the runner's loop runs it."""

    name = "mpc (C)"

    def __init__(self, lib: CLib, like: MPC):
        super().__init__(like.sample_time_s, like.command_limit_V)
        self.lib, self._like = lib, like

    def _step(self, reference_m, measurement):
        return self.lib.step(reference_m, measurement)

    def _reset(self):
        self.lib.reset()

    def describe(self):
        return self._like.describe()


def _compile(tmp, ctrl, name, precision="double") -> CLib:
    prov = Provenance("controller mpc", ctrl.sample_time_s)
    header, source = write_mpc_c(ctrl, tmp, name=name, provenance=prov, precision=precision)
    so = tmp / f"lib{name}.so"
    subprocess.run([CC, *CFLAGS, "-o", str(so), str(source), "-lm"], check=True,
                   capture_output=True, text=True)
    return CLib(so, name)


@pytest.fixture(scope="module")
def ctrl():
    return build_controller("mpc", DM)


@pytest.fixture(scope="module")
def clib(ctrl, tmp_path_factory):
    return _compile(tmp_path_factory.mktemp("c_mpc"), ctrl, "tlw_mpc")


_STEP = Scenario(duration_s=10.0, step_m=0.01, step_time_s=0.2)
SCENARIOS = {
    "nominal step": (PARAMS, _STEP),
    "mass x2": (load_mass_variants(PARAMS, [2.0])[0][1], _STEP),
    "step onto the stroke limit": (PARAMS, Scenario(duration_s=10.0, step_m=-0.7, step_time_s=0.2)),
    "force step -6000 N": (PARAMS, Scenario(duration_s=10.0, step_m=0.0, force_step_N=-6000.0,
                                           force_step_time_s=1.0)),
}
CONSTRAINED = ("step onto the stroke limit", "force step -6000 N")


@pytest.fixture(scope="module")
def records(ctrl):
    return {key: run_closed_loop(ctrl, p, s) for key, (p, s) in SCENARIOS.items()}


def _replay(ctrl: MPC, lib: CLib, res):
    ctrl.reset()
    lib.reset()
    du, status_mismatch, active_mismatch, solved, iters = 0.0, [], [], 0, 0
    measured = res.measured.tolist()
    for k, (r, y) in enumerate(zip(res.reference_m.tolist(), measured)):
        u_py, u_c = ctrl.step(r, y), lib.step(r, y)
        du = max(du, abs(u_py - u_c))
        status = lib.status()
        if ctrl.status_log_[-1] != status:
            status_mismatch.append(k)
        elif ctrl.active_set_ != lib.active_set():
            active_mismatch.append(k)
        elif status == "solved" and ctrl._qp_state[1] != lib.iterations():
            active_mismatch.append(k)          # the same iterations: the same warm start
        if status == "solved":
            solved += 1
            iters = max(iters, lib.iterations())
    return du, status_mismatch, active_mismatch, solved, iters


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_replay_agrees_with_python(ctrl, clib, records, scenario):
    res = records[scenario]
    assert res.time_s.size >= 10_000
    du, status_mismatch, active_mismatch, solved, iters = _replay(ctrl, clib, res)
    assert du <= TOL_V, f"max |du| {du:.3g} V"
    assert status_mismatch == [] and active_mismatch == []
    if scenario in CONSTRAINED:          # the constraints are exercised, not only the shortcut
        assert solved >= 200 and iters >= 2
    assert ctrl.fallbacks_ == 0


@pytest.mark.parametrize("settings", [
    # the branches the catalogue's MPC does not take: a rate limit, the integral instead of the
    # disturbance, no stroke rows, no move profile, no shortcut, a fixed operating stroke
    {"rate_limit_V_per_sample": 0.2, "offset_free": "integral",
     "stroke_limits_m": (-math.inf, math.inf), "move_limits": None, "operating_stroke_m": 2.0,
     "dead_zone": False},
    {"rate_limit_V_per_sample": 0.5, "unconstrained_shortcut": False,
     "stroke_lookahead_samples": 20, "stroke_limits_m": (-math.inf, 2.05)},
], ids=["rate, integral, no stroke rows", "rate, no shortcut, one stroke limit"])
def test_other_configurations_agree(settings, tmp_path):
    ctrl = MPC(DM, horizon=8, **settings)
    lib = _compile(tmp_path, ctrl, "cfg")
    res = run_closed_loop(ctrl, PARAMS, Scenario(duration_s=2.0, step_m=0.1, step_time_s=0.1))
    du, status_mismatch, active_mismatch, solved, _ = _replay(ctrl, lib, res)
    assert du <= TOL_V and status_mismatch == [] and active_mismatch == []
    assert solved >= 20                        # the rate limit is active after the step


def test_closed_loop_with_the_c_controller(ctrl, clib):
    params, scenario = SCENARIOS["force step -6000 N"]
    py = run_closed_loop(ctrl, params, scenario, path="python")     # MPC.step at every sample
    c = run_closed_loop(CMPC(clib, ctrl), params, scenario)
    assert c.settings["path"] == "python"         # controller.step called at every sample
    # the plant integrates the same commands: rounding of the law only
    assert np.max(np.abs(c.command_V - py.command_V)) <= TOL_V
    assert np.max(np.abs(c.stroke_m - py.stroke_m)) <= 1e-9
    m_py, m_c = py.step_metrics(), c.step_metrics()
    for field in ("iae_m_s", "ise_m2_s", "control_energy_V2_s", "saturation_time_s", "abs_offset_m"):
        a, b = getattr(m_py, field), getattr(m_c, field)
        assert math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-12), field
    assert m_c.saturation_time_s > 0          # the voltage limit was reached


@pytest.fixture(scope="module")
def small():
    """A short-horizon MPC for the file-handling checks (its source is 30 kB, not 2 MB)."""
    return MPC(DM, horizon=5, stroke_lookahead_samples=0)


def test_provenance_and_interface(small, clib, tmp_path):
    prov = Provenance("controller mpc", small.sample_time_s)
    assert clib.provenance == prov.text
    header, source = write_mpc_c(small, tmp_path, name="axis1", provenance=prov)
    for path in (header, source):
        assert path.read_text().startswith(prov.c_comment())
    text = source.read_text()
    assert prov.c_constant("axis1") in text
    assert "extern const char axis1_provenance[];" in header.read_text()
    includes = {line.split()[1] for line in text.splitlines() if line.startswith("#include")}
    assert includes == {'"axis1.h"', "<math.h>"}
    assert "malloc" not in text
    # a non-finite stroke: refused without touching the state, 0 V
    clib.reset()
    assert clib.step(2.0, (math.nan, 0.0, 0.0)) == 0.0
    assert clib._f["last_status"](clib.state) == 4


def test_existing_files_are_refused_without_force(small, tmp_path):
    prov = Provenance("controller mpc", small.sample_time_s)
    first = write_mpc_c(small, tmp_path, name="m", provenance=prov)
    before = first[1].read_text()
    with pytest.raises(OutputExistsError):
        write_mpc_c(small, tmp_path, name="m", provenance=prov)
    assert write_mpc_c(small, tmp_path, name="m", provenance=prov, force=True) == first
    assert first[1].read_text() == before


def test_unsupported_configurations_are_refused(small, tmp_path):
    prov = Provenance("controller mpc", small.sample_time_s)
    osqp_mpc = MPC(DM, horizon=5, solver="osqp-direct")
    with pytest.raises(MPCExportError, match="solver='active-set'"):
        write_mpc_c(osqp_mpc, tmp_path, name="m", provenance=prov)
    with pytest.raises(MPCExportError, match="name: expected a C identifier"):
        write_mpc_c(small, tmp_path, name="2nd axis", provenance=prov)
    with pytest.raises(MPCExportError, match="precision"):
        write_mpc_c(small, tmp_path, name="m", provenance=prov, precision="half")
    assert list(tmp_path.iterdir()) == []


def test_float_variant_error(ctrl, records, tmp_path):
    # float arithmetic throughout: the observer's rounding accumulates (on the recorded inputs
    # the commands drift up to 2.7 V from the double ones over 10 s), but in the loop the
    # feedback corrects it: the stroke stays within FLOAT_ERROR["closed_loop_stroke_m"]
    flib = _compile(tmp_path, ctrl, "tlw_mpc_f", precision="float")
    params, scenario = SCENARIOS["step onto the stroke limit"]
    run = run_closed_loop(CMPC(flib, ctrl), params, scenario)
    err = np.max(np.abs(run.stroke_m - records["step onto the stroke limit"].stroke_m))
    assert 0 < err <= FLOAT_ERROR["closed_loop_stroke_m"]
