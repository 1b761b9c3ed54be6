"""The controllers exported as C99 (tlw.export.c_controllers) against the Python controllers.

Reference: two independent implementations of the same law agreeing -- the Python
controller's ``step`` and the generated C, compiled with the strictest warnings and called
through ctypes -- on measurement and reference sequences recorded in closed loop on the
nonlinear plant (nominal step, mass x2, a saturating step, a force step), sample by sample,
and in closed loop themselves.
"""

import copy
import ctypes
import math
import shutil
import subprocess

import numpy as np
import pytest

from tlw.design.base import Controller, DesignError
from tlw.design.catalogue import build_controller
from tlw.design.metrics import StepMetrics
from tlw.design.pid import PID
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import Scenario, run_closed_loop
from tlw.design.sweeps import load_mass_variants
from tlw.design.verdict import judge
from tlw.export.c_controllers import (FLOAT_ERROR_V, ExportError, delay_line_start, packed_law,
                                      write_controller_c)
from tlw.export.provenance import Provenance
from tlw.plant.atomic import OutputExistsError
from tlw.plant.params import load_params

CC = shutil.which("cc")
pytestmark = pytest.mark.skipif(CC is None, reason="no C compiler (cc) on PATH: the generated "
                                                   "C cannot be compiled and run")
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-shared", "-fPIC"]

# Commands: the C evaluates the fastlaws kernels' expressions in the same order; numpy's dot
# products in the Python controllers round differently (OpenBLAS), about 1e-16 relative, which
# the observers' SI gains (pressures of 1e7 Pa) amplify to about 2e-11 V here; compared
# before the inverse dead zone, whose ramp multiplies it by its slope (_before_dead_zone).
U_TOL_V = 1e-9
# Closed-loop metrics: the same plant driven by commands equal to 1e-10 V.
METRIC_RTOL = 1e-9

NAMES = ("pi", "pid", "statefb", "lqr", "deadbeat", "sequence")
DURATION_S = 2.5            # 2500 samples at 1 ms; four scenarios: 10,000 per controller
NOMINAL = Scenario(duration_s=DURATION_S, step_m=0.01, step_time_s=0.1, seed=3)
SCENARIOS = {
    "nominal": (NOMINAL, 1.0),
    "mass x2": (NOMINAL, 2.0),
    "saturating": (Scenario(duration_s=DURATION_S, step_m=0.2, step_time_s=0.1, seed=5,
                            command_dac=True), 1.0),
    "force step": (Scenario(duration_s=DURATION_S, step_m=0.0, force_step_N=2000.0,
                            force_step_time_s=0.3, seed=7), 1.0),
}


class CLaw:
    """A generated controller compiled into a shared library, called through ctypes."""

    def __init__(self, directory, name, precision="double"):
        src = directory / f"{name}.c"
        lib_path = directory / f"{name}.so"
        done = subprocess.run([CC, *CFLAGS, "-o", str(lib_path), str(src), "-lm"],
                              capture_output=True, text=True)
        assert done.returncode == 0, f"{src.name} does not compile cleanly:\n{done.stderr}"
        self.lib = ctypes.CDLL(str(lib_path))
        real = ctypes.c_double if precision == "double" else ctypes.c_float
        self._step = getattr(self.lib, f"{name}_step")
        self._step.restype = real
        self._step.argtypes = [ctypes.c_void_p, real, real, real, real]
        self._reset = getattr(self.lib, f"{name}_reset")
        getattr(self.lib, f"{name}_init")
        self.state = ctypes.create_string_buffer(8 * 1024)
        getattr(self.lib, f"{name}_init")(self.state)
        self.provenance = ctypes.string_at(ctypes.addressof(
            ctypes.c_char.in_dll(self.lib, f"{name}_provenance"))).decode()

    def reset(self):
        self._reset(self.state)

    def step(self, r, m0, m1, m2):
        return self._step(self.state, r, m0, m1, m2)


class CController(Controller):
    """The compiled law as a workbench controller, for the Python closed-loop runner."""

    name = "c"

    def __init__(self, law: CLaw, like: Controller):
        super().__init__(like.sample_time_s, like.command_limit_V)
        self.law = law

    def _reset(self):
        self.law.reset()

    def _step(self, reference_m, measurement):
        return self.law.step(reference_m, *measurement)


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def controllers(params):
    model = design_model_from_plant(params)
    return {name: build_controller(name, model) for name in NAMES}


@pytest.fixture(scope="module")
def exported(controllers, tmp_path_factory):
    """name -> (directory, provenance): each controller written as C in double."""
    out = {}
    for name in NAMES:
        d = tmp_path_factory.mktemp(f"c_{name}")
        prov = Provenance(f"controller {name}", controllers[name].sample_time_s)
        write_controller_c(controllers[name], d, name=name, provenance=prov)
        out[name] = (d, prov)
    return out


@pytest.fixture(scope="module")
def laws(exported):
    """name -> CLaw: each exported controller compiled once (-Werror) and loaded."""
    return {name: CLaw(d, name) for name, (d, _) in exported.items()}


@pytest.fixture(scope="module")
def recorded(controllers, params):
    """name -> {scenario: ClosedLoopResult}, the Python controllers on the nonlinear plant."""
    heavy = dict(load_mass_variants(params, [2.0]))[2.0]
    return {name: {case: run_closed_loop(controllers[name], heavy if f == 2.0 else params, sc)
                   for case, (sc, f) in SCENARIOS.items()} for name in NAMES}


def _replay_python(controller, res) -> np.ndarray:
    controller.reset()
    return np.array([controller.step(r, m) for r, m in zip(res.reference_m, res.measured)])


def _replay_c(law: CLaw, res) -> np.ndarray:
    law.reset()
    return np.array([law.step(r, *m) for r, m in zip(res.reference_m.tolist(),
                                                      res.measured.tolist())])


def _before_dead_zone(u: np.ndarray, dz) -> np.ndarray:
    """The law's output before its inverse dead zone ``dz`` (a DeadZoneCompensation, None:
    none), from the command ``u``: the ramp inside +-threshold has the slope 1 + width /
    threshold (301 for the state feedback's 1 mV), which multiplies any rounding by it."""
    if dz is None or dz.width_V <= 0.0:
        return u
    ramp = np.abs(u) < dz.threshold_V + dz.width_V
    return np.where(ramp, u / (1.0 + dz.width_V / dz.threshold_V), u - np.copysign(dz.width_V, u))


@pytest.mark.parametrize("name", NAMES)
def test_commands_agree_on_recorded_scenarios(name, controllers, laws, recorded):
    law = laws[name]
    runs = recorded[name]
    assert sum(res.time_s.size for res in runs.values()) >= 10_000
    dz = getattr(controllers[name], "dead_zone", None)
    dz = dz if hasattr(dz, "threshold_V") else None
    if dz is not None:                   # the helper inverts the law's own inverse dead zone
        v = np.linspace(-0.02, 0.02, 41)
        np.testing.assert_allclose(_before_dead_zone(np.array([dz(x) for x in v]), dz), v, atol=1e-15)
    for case, res in runs.items():
        u_py = _replay_python(controllers[name], res)
        u_c = _replay_c(law, res)
        # Compared before the inverse dead zone, which is the same pure function in both.
        worst = float(np.max(np.abs(_before_dead_zone(u_c, dz) - _before_dead_zone(u_py, dz))))
        assert worst <= U_TOL_V, f"{name}, {case}: commands differ by up to {worst:.3g} V"
        assert np.ptp(u_py) > 0.1, f"{name}, {case}: the scenario does not exercise the law"


def _metric_values(m: StepMetrics) -> dict:
    return {k: v for k, v in vars(m).items() if isinstance(v, float)}


@pytest.mark.parametrize("name", NAMES)
def test_compiled_law_in_closed_loop_reproduces_the_python_run(name, controllers, laws,
                                                               recorded, params):
    python_run = recorded[name]["nominal"]
    c_run = run_closed_loop(CController(laws[name], controllers[name]), params, NOMINAL)
    assert c_run.settings["path"] == "python"           # the runner called the C each sample
    np.testing.assert_allclose(c_run.command_V, python_run.command_V, rtol=0, atol=U_TOL_V)
    mp, mc = python_run.step_metrics(), c_run.step_metrics()
    for key in ("settling_time_s", "overshoot_percent", "offset_m"):
        a, b = getattr(mp, key), getattr(mc, key)
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=METRIC_RTOL,
                                                                  abs_tol=1e-15), key
    np.testing.assert_allclose(list(_metric_values(mc).values()),
                               list(_metric_values(mp).values()), rtol=METRIC_RTOL, atol=1e-15)
    vp, vc = judge(python_run), judge(c_run)
    assert (vc.status, vc.passed, vc.failures) == (vp.status, vp.passed, vp.failures)


def test_generated_code_is_self_contained_and_carries_its_provenance(exported, laws):
    for name in NAMES:
        d, prov = exported[name]
        src, hdr = (d / f"{name}.c").read_text(), (d / f"{name}.h").read_text()
        for text in (src, hdr):
            assert text.startswith(prov.c_comment())
            for word in ("malloc", "calloc", "realloc", "free(", "printf"):
                assert word not in text, f"{name}: {word}"
        includes = [line for line in src.splitlines() + hdr.splitlines()
                    if line.startswith("#include")]
        assert includes == ["#include <math.h>", f'#include "{name}.h"']
        assert f"extern const char {name}_provenance[];" in hdr
        assert laws[name].provenance == prov.text


def test_float_variant_compiles_and_stays_within_its_stated_error(controllers, recorded,
                                                                  tmp_path):
    for name in ("pid", "lqr"):
        kind = packed_law(controllers[name])[0]
        write_controller_c(controllers[name], tmp_path, name=f"f_{name}", precision="float",
                           provenance=Provenance(f"controller {name}", 1e-3))
        assert "typedef float f_" in (tmp_path / f"f_{name}.h").read_text()
        law = CLaw(tmp_path, f"f_{name}", precision="float")
        res = recorded[name]["nominal"]
        u_py = _replay_python(controllers[name], res)
        assert np.max(np.abs(_replay_c(law, res) - u_py)) <= FLOAT_ERROR_V[kind]


def test_the_dead_beat_reference_path_is_shifted_where_it_is_a_delay_line(controllers):
    kind, fp, ip, _ = packed_law(controllers["deadbeat"])
    n, ny, ng = (int(v) for v in ip[:3])
    start = delay_line_start(fp, ip)
    assert 0 < start < ng // 2                   # the filter's states, then the delay line
    # A row that is not a pure delay moves the start past it; none at all leaves no shift.
    o_bg = n * n + n + ny * n + n * ny + n + n + ng + n * ng
    bent = fp.copy()
    bent[o_bg + ng - 3] = 1e-3                   # B_g feeds the third row from the end
    assert delay_line_start(bent, ip) == ng - 2
    bent[o_bg + ng - 1] = 1e-3
    assert delay_line_start(bent, ip) == ng


def test_refusals(controllers, tmp_path, params):
    prov = Provenance("controller x", 1e-3)
    adaptive = build_controller("adaptive", design_model_from_plant(params))
    with pytest.raises(ExportError, match="no C translation for SelfTuningController") as info:
        write_controller_c(adaptive, tmp_path, name="adaptive", provenance=prov)
    assert isinstance(info.value, DesignError) and "\n" not in str(info.value)
    subclass = copy.copy(controllers["pi"])
    subclass.__class__ = type("TunedPID", (PID,), {})     # a subclass may change the law
    with pytest.raises(ExportError, match="no C translation for TunedPID"):
        write_controller_c(subclass, tmp_path, name="tuned", provenance=prov)
    with pytest.raises(ExportError, match="name: expected a C identifier"):
        write_controller_c(controllers["pi"], tmp_path, name="1pi", provenance=prov)
    with pytest.raises(ExportError, match="precision: expected one of"):
        write_controller_c(controllers["pi"], tmp_path, name="pi", provenance=prov,
                           precision="half")
    write_controller_c(controllers["pi"], tmp_path, name="pi", provenance=prov)
    before = (tmp_path / "pi.c").read_text()
    with pytest.raises(OutputExistsError, match="pass --force"):
        write_controller_c(controllers["pid"], tmp_path, name="pi", provenance=prov)
    assert (tmp_path / "pi.c").read_text() == before
    write_controller_c(controllers["pid"], tmp_path, name="pi", provenance=prov, force=True)
    assert (tmp_path / "pi.c").read_text() != before


def test_run_export_writes_the_catalogue_design(tmp_path):
    from tlw.export_job import run_export
    summary = run_export("pi", model=None, params_file=None, sample_time_s=None, out=tmp_path,
                         precision="double", force=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pi.c", "pi.h"]
    assert "pi.c" in summary["text"] and summary["files"]
    assert "controller pi; sample time 0.001 s" in (tmp_path / "pi.h").read_text()
    with pytest.raises(OutputExistsError, match="pi.h exists"):       # before the design
        run_export("pi", model=None, params_file=None, sample_time_s=None, out=tmp_path,
                   precision="double", force=False)
