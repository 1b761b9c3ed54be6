"""MATLAB interchange: models and controllers as .mat files, read back with scipy.io.loadmat.

What a MATLAB user builds from the file (ss(A, B, C, D, Ts, 'InputDelay', ...)) is rebuilt
here with python-control from the loaded variables and compared with the workbench's own
model or controller.
"""

import hashlib
import pickle

import control
import numpy as np
import pandas as pd
import pytest
import scipy.io

from tlw.design.base import DeadZoneCompensation
from tlw.design.catalogue import build_controller
from tlw.design.matfile import controller_mat_bytes, controller_mat_variables, write_controller_mat
from tlw.design.pid import PID
from tlw.design.plant_model import design_model_from_plant
from tlw.identify.matfile import MatFileError, write_model_mat
from tlw.identify.modelfile import GreyBoxModel, save_model
from tlw.identify.models import LinearModel
from tlw.plant.atomic import OutputExistsError
from tlw.plant.errors import TlwError
from tlw.plant.foreign import read_foreign_file
from tlw.plant.params import load_params
from tlw.plant.units import ColumnMapping

# An ARX(4, 4, 1) as `tlw identify` fits it from the bundled PRBS at 100 Hz: poles near z = 1,
# the realisation's conditioning is what the 1e-12 below is a test of.
ARX_NUM = [0.0, 2.98747531e-05, 2.92594983e-05, -1.89422024e-05, 5.58861777e-06]
ARX_DEN = [1.0, -3.19273995, 3.79271077, -1.96716117, 0.36729981]


def _models():
    yield "oe", LinearModel("oe", control.tf([0.1], [1, -0.9], 0.01), 0.01, ("command_V",), ("stroke_m",))
    yield "arx", LinearModel("arx", control.tf(ARX_NUM, ARX_DEN, 0.01), 0.01, ("command_V",), ("stroke_m",),
                             K=[[3.19273995], [-3.79271077], [1.96716117], [-0.36729981]],
                             noise_variance=[9.6e-10],
                             settings={"input_offsets": [-0.186], "output_offsets": [2.0155]})
    # Continuous, with an input delay: K wn^2 / (s (s^2 + 2 zeta wn s + wn^2)), 4 ms.
    yield "tf_delay", LinearModel("tf", control.tf([0.2 * 26.0 ** 2], [1.0, 2 * 0.05 * 26.0, 26.0 ** 2, 0.0]),
                                  0.001, ("command_V",), ("stroke_m",), settings={"input_delay_s": 0.004})
    a = [[0.9, 0.1, 0.0], [-0.2, 0.8, 0.05], [0.0, 0.0, 0.7]]
    yield "ss_two_outputs", LinearModel(
        "ss", control.ss(a, [[0.0], [1e-3], [2.0]], [[1.0, 0.0, 0.0], [0.0, 3e5, 1e4]], [[0.0], [0.0]], 0.001),
        0.001, ("command_V",), ("stroke_m", "pressure_1_Pa"), K=np.full((3, 2), 0.01), noise_variance=[1e-10, 1e6])


MODELS = dict(_models())


def _load(path):
    return scipy.io.loadmat(path, simplify_cells=True)


def _names(v, key):
    names = v[key]
    return [names] if isinstance(names, str) else list(names)


def _matrices(v):
    """A, B, C, D as 2-D arrays of the shapes MATLAB holds (simplify_cells squeezes them)."""
    nx, nu, ny = len(_names(v, "StateName")), len(_names(v, "InputName")), len(_names(v, "OutputName"))
    shapes = {"A": (nx, nx), "B": (nx, nu), "C": (ny, nx), "D": (ny, nu)}
    return [np.asarray(v[k], float).reshape(shapes[k]) for k in "ABCD"]


def _system_from_file(v):
    """What ``ss(A, B, C, D, Ts)`` gives in MATLAB."""
    return control.ss(*_matrices(v), float(v["Ts"]))


@pytest.mark.parametrize("name", list(MODELS))
def test_model_round_trip(tmp_path, name):
    model = MODELS[name]
    v = _load(write_model_mat(model, tmp_path / f"{name}.mat"))
    ss = control.ss(model.sys)
    for key, mine in zip("ABCD", _matrices(v)):
        np.testing.assert_array_equal(mine, np.asarray(getattr(ss, key)), err_msg=key)   # bit-exact
    assert float(v["Ts"]) == (0.0 if model.is_continuous else model.sys.dt)
    assert float(v["InputDelay"]) == model.input_delay_s
    assert _names(v, "InputName") == list(model.input_names)
    assert _names(v, "OutputName") == list(model.output_names)
    assert _names(v, "StateName") == [f"x{i + 1}" for i in range(ss.nstates)]
    if model.sys.issiso():
        tf = control.tf(model.sys)
        np.testing.assert_array_equal(np.atleast_1d(v["num"]), tf.num[0][0])
        np.testing.assert_array_equal(np.atleast_1d(v["den"]), tf.den[0][0])
    else:
        assert "num" not in v and "den" not in v
    if model.K is not None and not model.is_continuous:
        np.testing.assert_array_equal(np.reshape(v["K"], model.K.shape), model.K)
    head = v["tlw"]
    assert (head["format"], head["kind"], head["estimator"]) == ("tlw-matlab", "model", model.kind)
    assert "sys = ss(A, B, C, D, Ts, 'InputDelay', InputDelay" in v["howto"]


@pytest.mark.parametrize("name", list(MODELS))
def test_exported_ss_reproduces_the_models_responses(tmp_path, name):
    model = MODELS[name]
    v = _load(write_model_mat(model, tmp_path / f"{name}.mat"))
    mine = _system_from_file(v)
    ts = float(v["Ts"])
    w = np.logspace(-1, np.log10(0.9 * np.pi / (ts or 1e-3)), 60)
    delay = np.exp(-1j * w * float(v["InputDelay"]))
    ours = control.frequency_response(mine, w).complex.reshape(mine.noutputs, -1) * delay
    theirs = control.frequency_response(model.sys, w).complex.reshape(mine.noutputs, -1) \
        * np.exp(-1j * w * model.input_delay_s)
    # 1e-12 of the peak gain. The ARX's denominator sums to 1.1e-4 from coefficients up to 3.8:
    # near z = 1 python-control's dense solve on its companion form (the exported ss) is off by
    # 1.6e-12 from the exact rational value (its polynomial form by 4e-14): 1e-11 there.
    tol = (1e-11 if name == "arx" else 1e-12) * np.abs(theirs).max()
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=tol)
    t = np.arange(200) * (ts or 1e-3)
    y_ours = control.step_response(mine, t).outputs
    y_theirs = control.step_response(model.sys, t).outputs
    np.testing.assert_allclose(y_ours, y_theirs, rtol=1e-12, atol=1e-12 * np.abs(y_theirs).max())
    if model.sys.issiso():      # the transfer function the file gives: tf(num, den, Ts)
        tf = control.tf(np.atleast_1d(v["num"]), np.atleast_1d(v["den"]), ts)
        g = control.frequency_response(tf, w).complex.reshape(-1) * delay
        np.testing.assert_allclose(g, theirs.reshape(-1), rtol=0, atol=tol)


def test_model_file_hash_offsets_and_refusals(tmp_path):
    model = MODELS["arx"]
    json_file = save_model(tmp_path / "arx.json", model)
    v = _load(write_model_mat(model, tmp_path / "arx.mat", model_file=json_file))
    assert v["tlw"]["source_model_sha256"] == hashlib.sha256(json_file.read_bytes()).hexdigest()
    assert float(v["InputOffset"]) == -0.186 and float(v["OutputOffset"]) == 2.0155
    assert float(v["NoiseVariance"]) == 9.6e-10
    with pytest.raises(OutputExistsError, match="--force"):
        write_model_mat(model, tmp_path / "arx.mat")
    write_model_mat(MODELS["oe"], tmp_path / "arx.mat", force=True)
    assert _load(tmp_path / "arx.mat")["tlw"]["estimator"] == "oe"
    with pytest.raises(MatFileError, match=r"expected a \.mat file name") as exc:
        write_model_mat(model, tmp_path / "arx.json.txt")
    assert isinstance(exc.value, TlwError)
    greybox = GreyBoxModel(load_params(None), {}, {}, np.zeros((0, 0)))
    with pytest.raises(MatFileError, match="grey-box"):
        write_model_mat(greybox, tmp_path / "gb.mat")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arx.json", "arx.mat"]   # nothing half-written


# ---------------------------------------------------------------------------- controllers

@pytest.fixture(scope="module")
def design_model():
    return design_model_from_plant(load_params(None))


@pytest.fixture(scope="module")
def designed(design_model):
    """``designed(name)``: the catalogue's controller, designed once per module."""
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = build_controller(name, design_model)
        return cache[name]
    return get


def _record(stroke_scale_m, n=300, seed=4):
    """A short record: a reference step and a stroke moving by about ``stroke_scale_m`` [m], the
    chamber pressures by kilopascals, about (2 m, 8 MPa, 6 MPa): the loop stays linear."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    z = np.c_[2.0 + stroke_scale_m * (np.sin(9.0 * t) + 0.02 * rng.standard_normal(n)),
              8e6 + 2e3 * np.sin(5.0 * t) + 50.0 * rng.standard_normal(n),
              6e6 - 1e3 * np.sin(5.0 * t) + 50.0 * rng.standard_normal(n)]
    r = np.where(t < 0.05, 2.0, 2.0 + 0.8 * stroke_scale_m)
    return r, z


def _commands_from_file(v, r, z):
    """The commands a MATLAB user gets from the file: the law from (w - InputOffset), then the
    chain of ``howto`` (feedforward, clipping, dead-zone inverse, saturation)."""
    a, b, c, d = _matrices(v)
    nl = v["nonlinear"]
    offset = np.asarray(v["InputOffset"], float).reshape(4)
    first = np.r_[z[0, 0], z[0]]
    offset = np.where(np.isnan(offset), first, offset)     # NaN: the first measurement
    lo, hi = np.asarray(v["law_output_limit_V"], float)
    c_lo, c_hi = np.asarray(v["command_limit_V"], float)
    width, thr = float(nl["dead_zone_V"]), float(nl["dead_zone_threshold_V"])

    def dzinv(v):                       # howto's MATLAB line, term by term
        return v + np.sign(v) * width * (abs(v) >= thr) + v * (width / thr) * (abs(v) < thr)
    x = np.zeros(a.shape[0])
    out = []
    for rk, zk in zip(r, z):
        w = np.r_[rk, zk] - offset
        law = float((c @ x + d @ w)[0])
        x = a @ x + b @ w
        vk = min(max(law + float(nl["feedforward_V"]), lo), hi)
        out.append((min(max(dzinv(vk), c_lo), c_hi), law))
    return np.array(out)


@pytest.mark.parametrize("name", ["pi", "lqr", "mpc"])
def test_exported_law_reproduces_the_controllers_commands(tmp_path, designed, name):
    controller = designed(name)
    v = _load(write_controller_mat(controller, tmp_path / f"{name}.mat", name=name))
    # The PI's gain is 3.5 V/m; the state feedback's and the MPC's are thousands of V/m.
    r, z = _record(2e-3 if name == "pi" else 5e-6)
    if name == "pi":                      # the PID's zero state is a start at r = y = 0
        r, z = r - r[0], z - z[0]
    if name == "mpc":                     # a reference at the start: the move profile stays put
        r = np.full_like(r, z[0, 0])
    controller.reset()
    expected = np.array([controller.step(rk, zk) for rk, zk in zip(r, z)])
    got, law = _commands_from_file(v, r, z).T
    assert np.abs(law).max() < 0.5 * controller.command_limit_V       # linear: nothing saturated
    assert np.ptp(law) > 1e-3                                          # and the law did something
    # 1e-9 V: the same arithmetic in another order (the controllers' own recursions against
    # the state-space form) over 300 samples.
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    assert _names(v, "InputName") == ["reference_m", "stroke_m", "pressure_1_Pa", "pressure_2_Pa"]
    assert _names(v, "OutputName") == ["command_V"] and float(v["Ts"]) == controller.sample_time_s
    assert v["tlw"]["kind"] == "controller" and v["tlw"]["linear_law"] == "whole controller"
    assert "K = ss(A, B, C, D, Ts" in v["howto"] and "dead-zone inverse" in v["howto"]


def test_controller_parameters_limits_and_nonlinear_fields(tmp_path):
    pid = PID(2.0, 0.5, 0.1, sample_time_s=1e-3, derivative_filter_N=8.0, command_limit_V=9.0,
              dead_zone=DeadZoneCompensation(0.3, 1e-3), feedforward=0.05, anti_windup="clamping")
    v = _load(write_controller_mat(pid, tmp_path / "pid.mat"))
    p = v["parameters"]
    assert (p["kp_V_per_m"], p["ki_V_per_m_s"], p["kd_V_s_per_m"]) == (2.0, 0.5, 0.1)
    assert p["integral_time_s"] == pytest.approx(4.0) and p["derivative_time_s"] == pytest.approx(0.05)
    assert p["derivative_filter_time_s"] == pytest.approx(0.05 / 8.0)
    assert np.asarray(v["command_limit_V"]).tolist() == [-9.0, 9.0]
    assert np.isinf(np.asarray(v["law_output_limit_V"])).all()       # a PID saturates after the inverse
    nl = v["nonlinear"]
    assert (nl["feedforward_V"], nl["dead_zone_V"], nl["dead_zone_threshold_V"]) == (0.05, 0.3, 1e-3)
    assert nl["anti_windup"].startswith("clamping")
    np.testing.assert_array_equal(np.asarray(v["InputOffset"]), np.zeros(4))
    law = pid.measurement_law()
    for key, mine in zip("ABCD", _matrices(v)):
        np.testing.assert_array_equal(mine, np.asarray(getattr(law, key)), err_msg=key)


def test_controllers_without_a_linear_law_and_the_sequence(tmp_path, designed):
    v = _load(write_controller_mat(designed("adaptive"), tmp_path / "adaptive.mat"))
    assert "A" not in v and v["tlw"]["linear_law"] == "none" and "no linear law" in v["howto"]
    assert v["parameters"]["control_period_s"] == pytest.approx(0.02)
    seq = designed("sequence")
    v = _load(write_controller_mat(seq, tmp_path / "sequence.mat"))
    assert v["tlw"]["linear_law"] == "fine phase only" and "fine phase" in v["nonlinear"]["valid_while"]
    np.testing.assert_array_equal(_matrices(v)[0], np.asarray(seq.fine.measurement_law().A))
    assert v["parameters"]["fine_entry_m"] == seq.fine_entry_m


def test_design_job_variables_travel_between_processes(designed):
    # tlw design builds the variables in a worker process and writes them in the parent.
    v = controller_mat_variables(designed("pi"), name="pi")
    data = controller_mat_bytes(pickle.loads(pickle.dumps(v)), source_model_sha256="ab" * 32)
    back = scipy.io.loadmat(__import__("io").BytesIO(data), simplify_cells=True)
    assert back["tlw"]["source_model_sha256"] == "ab" * 32 and "load('pi.mat')" in back["howto"]
    with pytest.raises(MatFileError, match="expected a .mat file name"):
        write_controller_mat(designed("adaptive"), "adaptive.json")


# ---------------------------------------------------------------------------- stand data in

@pytest.mark.parametrize("options", [{"do_compression": True, "oned_as": "column"},
                                     {"oned_as": "row"}, {"format": "4"}])
def test_stand_data_import_reads_savemat_files(tmp_path, options):
    n = 40
    t_ms = np.arange(n, dtype=float)
    stroke_mm = 2000.0 + 0.01 * t_ms
    scipy.io.savemat(tmp_path / "rec.mat", {"t": t_ms, "pos": stroke_mm, "u": np.sin(t_ms)}, **options)
    mapping = ColumnMapping.from_dict({"columns": {"t": ["time_s", "ms"], "pos": ["stroke_m", "mm"],
                                                   "u": ["command_V", "V"]}})
    data = read_foreign_file(tmp_path / "rec.mat", mapping)
    assert data.sample_rate_Hz == pytest.approx(1000.0) and data.metadata["source_format"] == "mat"
    np.testing.assert_allclose(data["stroke_m"], stroke_mm * 1e-3, rtol=1e-15)
    np.testing.assert_array_equal(data["command_V"], np.sin(t_ms))


# ---------------------------------------------------------------------------- tlw identify

def test_identify_job_writes_a_mat_model_and_its_plots(tmp_path):
    from tlw.identify_job import run_identify
    from tlw.identify.modelfile import IdentificationError
    from tlw.plant.standdata import StandData, write_stand_csv
    rng = np.random.default_rng(1)
    n = 600
    u = np.repeat(rng.choice([-1.0, 1.0], n // 20), 20)
    y = np.full(n, 2.0)
    for k in range(1, n):                    # y(k) - 2 = 0.95 (y(k-1) - 2) + 1e-3 u(k-1)
        y[k] = 2.0 + 0.95 * (y[k - 1] - 2.0) + 1e-3 * u[k - 1]
    frame = pd.DataFrame({"time_s": np.arange(n) * 1e-3, "command_V": u, "stroke_m": y})
    record = write_stand_csv(tmp_path / "rec.csv", StandData.from_frame(frame, {"sample_rate_Hz": 1000.0}))
    options = dict(validation=None, split=0.7, inputs=["command_V"], outputs=["stroke_m"], integrator=False,
                   mapping=None, free=None, params_file=None, force=False)
    summary = run_identify([str(record)], structure="arx", order="1,1,1", out=tmp_path / "m.mat", **options)
    assert summary["files"] == [str(tmp_path / n) for n in ("m.mat", "m.compare.png", "m.residuals.png")]
    v = _load(tmp_path / "m.mat")
    assert v["tlw"]["estimator"] == "arx" and float(v["Ts"]) == 1e-3
    assert v["tlw"]["data_sha256"] == hashlib.sha256(record.read_bytes()).hexdigest()
    # Noise-free data; 1e-5: the fit removes the means, which leaves a small intercept that the
    # ARX has no term for (measured: the pole off by 1.5e-6).
    np.testing.assert_allclose(np.atleast_1d(v["den"]), [1.0, -0.95], atol=1e-5)
    with pytest.raises(IdentificationError, match="grey-box model is written as JSON only"):
        run_identify([str(record)], structure="greybox", order=None, out=tmp_path / "gb.mat",
                     **{**options, "free": "x"})
