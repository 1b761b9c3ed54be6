"""Model files (JSON, versioned, no pickle) and the foreign-file reader behind the real data."""

import json
from pathlib import Path

import control
import numpy as np
import pytest

from tlw.identify.experiment import Experiment
from tlw.identify.modelfile import GreyBoxModel, ModelFileError, load_model, save_model
from tlw.identify.models import LinearModel
from tlw.plant import load_params
from tlw.plant.errors import StandDataError
from tlw.plant.foreign import read_foreign_file
from tlw.plant.units import ColumnMapping


def _model():
    sys = control.tf([0.0, 0.02, 0.01], [1.0, -1.5, 0.7], 0.001)
    return LinearModel("arx", sys, 0.001, ("command_V",), ("stroke_m",), K=[[1.5], [-0.7]],
                       parameters=[-1.5, 0.7, 0.02, 0.01], parameter_names=("a1", "a2", "b1", "b2"),
                       covariance=np.diag([1e-4, 2e-4, 3e-6, 4e-6]), noise_variance=[1e-8],
                       settings={"na": 2, "nb": 2, "nk": 1})


def test_linear_round_trip(tmp_path):
    m = _model()
    e = Experiment.from_arrays(np.ones(10), np.ones(10), 0.001, input_names=("command_V",),
                               output_names=("stroke_m",), name="run.csv")
    path = save_model(tmp_path / "m.json", m, experiments=[e], figures={"fit_percent": 93.1})
    back = load_model(path)
    assert back.kind == "arx" and back.sys.dt == 0.001
    np.testing.assert_array_equal(back.covariance, m.covariance)
    np.testing.assert_array_equal(back.K, m.K)
    assert back.parameter_names == m.parameter_names and dict(back.settings) == {"na": 2, "nb": 2, "nk": 1}
    np.testing.assert_allclose(back.sys.num[0][0], m.sys.num[0][0])
    content = json.loads(path.read_text())
    assert content["format"] == "tlw-model" and content["version"] == 1
    assert content["data"][0]["name"] == "run.csv" and content["figures"]["fit_percent"] == 93.1
    with pytest.raises(FileExistsError):
        save_model(path, m)


def test_state_space_and_continuous(tmp_path):
    ss = control.ss([[0, 1], [-400, -12]], [[0], [1]], [[1, 0]], [[0]])
    m = LinearModel("tf", ss, 0.001, ("u",), ("y",))
    back = load_model(save_model(tmp_path / "c.json", m))
    assert back.is_continuous
    np.testing.assert_allclose(np.sort_complex(back.sys.poles()), np.sort_complex(ss.poles()))


def test_greybox_round_trip(tmp_path):
    p = load_params().replace("cylinder", coulomb_friction_N=812.5)
    g = GreyBoxModel(p, {"coulomb_friction": 812.5}, {"coulomb_friction": 3.1}, np.eye(1), {"free": ["coulomb_friction"]})
    path = save_model(tmp_path / "g.json", g)
    content = json.loads(Path(path).read_text())
    # In the file the estimates carry their units; read back they are named as fitted.
    assert content["estimates"] == {"coulomb_friction_N": 812.5}
    back = load_model(path)
    assert back.params.cylinder.coulomb_friction_N == 812.5 and back.std_errors["coulomb_friction"] == 3.1


def test_greybox_file_with_an_unknown_estimate_names_it(tmp_path):
    g = GreyBoxModel(load_params(), {"extend": 7e11}, {"extend": 1e9}, np.eye(1), {})
    path = Path(save_model(tmp_path / "g.json", g))
    path.write_text(path.read_text().replace("extend_Pa_s2_per_m6", "stretch"))
    with pytest.raises(ModelFileError, match="estimates.'stretch': not a free parameter"):
        load_model(path)


@pytest.mark.parametrize("content, message", [
    ({"format": "other"}, "not a tlw model file"),
    ({"format": "tlw-model", "version": 7, "kind": "arx"}, "version 7"),
    ({"format": "tlw-model", "version": 1, "kind": "neural"}, "unknown model kind 'neural'"),
    ({"format": "tlw-model", "version": 1, "kind": "arx", "system": {"type": "tf"}}, "malformed arx model"),
])
def test_bad_model_files(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ModelFileError, match=message):
        load_model(path)
    path.write_bytes(b"\x80\x04pickle")
    with pytest.raises(ModelFileError):
        load_model(path)


def test_foreign_mat_and_dat(tmp_path):
    import scipy.io
    n = 50
    scipy.io.savemat(tmp_path / "run.mat", {"valve": np.linspace(0, 1, n)[:, None], "p_bar": np.full((n, 1), 80.0)})
    m = ColumnMapping.from_dict({"columns": {"@sample": ["time_s", "ms"], "valve": ["command_V", "V"],
                                             "p_bar": ["pressure_1_Pa", "bar"]}})
    d = read_foreign_file(tmp_path / "run.mat", m)
    assert d.sample_rate_Hz == pytest.approx(1000.0) and d.frame["pressure_1_Pa"].iloc[0] == 8e6
    np.savetxt(tmp_path / "run.dat", np.c_[np.arange(n) * 0.5, np.arange(n) * 2.0], delimiter="\t")
    m = ColumnMapping.from_dict({"columns": {"@sample": ["time_s", "s"], "1": ["command_V", "V"], "2": ["stroke_m", "mm"]}})
    d = read_foreign_file(tmp_path / "run.dat", m)
    assert d.frame["stroke_m"].iloc[3] == pytest.approx(6e-3)
    with pytest.raises(StandDataError, match="signal 'absent' of the mapping not found"):
        read_foreign_file(tmp_path / "run.mat", ColumnMapping.from_dict(
            {"columns": {"@sample": ["time_s", "s"], "absent": ["command_V", "V"]}}))
