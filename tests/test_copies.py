"""Controllers and the models they are designed from can be copied and sent to worker
processes: the robustness study deep-copies a designed controller for every run and sends the
design model to its workers with cloudpickle. A read-only mapping that cannot be copied
(``types.MappingProxyType``) once broke the main job at that point."""

import copy
import warnings
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

from tlw.cli import main
from tlw.design.catalogue import build_controller
from tlw.design.plant_model import design_model_from_file
from tlw.plant.params import load_params

DATA = Path(__file__).resolve().parents[1] / "data"
REPOSITORY = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def identified_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("arx") / "arx.json"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main(["identify", str(DATA / "prbs_payload0kg.csv"), "--model", "arx",
                     "--order", "4,4,1", "--decimate", "10", "--out", str(path)])
    assert code == 0
    return design_model_from_file(path, load_params())


def _commands(controller, n=50):
    controller.reset()
    y = np.array([2.0, 0.0, 1e7, 1e7])
    return [controller.step(2.0 + 0.01 * (k > 5), y) for k in range(n)]


@pytest.mark.parametrize("name", ["pi", "mpc"])
def test_a_controller_from_an_identified_model_copies_and_pickles(identified_model, name):
    controller = build_controller(name, identified_model)
    expected = _commands(build_controller(name, identified_model))
    for twin in (copy.deepcopy(controller), cloudpickle.loads(cloudpickle.dumps(controller))):
        assert _commands(twin) == expected
    dm = cloudpickle.loads(cloudpickle.dumps(identified_model))
    assert dict(dm.identified.settings) == dict(identified_model.identified.settings)


def test_no_uncopyable_read_only_mappings_in_the_package():
    offenders = [str(p.relative_to(REPOSITORY)) for folder in ("plant", "identify", "design",
                                                               "report", "app", "export")
                 for p in (REPOSITORY / folder).rglob("*.py")
                 if "MappingProxyType(" in p.read_text() and p.name != "frozen_mapping.py"]
    assert offenders == [], "use tlw.plant.frozen_mapping.FrozenMapping, which copies and pickles"
