"""The one JSON encoding: numpy arrays and scalars to plain numbers, non-finite to null, all
the way down, and the version heading every top-level object."""

import json
import math

import numpy as np
import pytest

from tlw import __version__
from tlw.plant.jsonio import dumps, jsonable


@pytest.mark.parametrize("value, expected", [
    (np.array([1.0, np.nan, -np.inf, 2.5]), [1.0, None, None, 2.5]),
    (np.array([[1.0, 2.0], [3.0, np.nan]]), [[1.0, 2.0], [3.0, None]]),
    (np.array([1, 2], dtype=np.int32), [1, 2]),
    (np.array([True, False]), [True, False]),
    ([1.0, math.nan, np.float32(0.5), (np.int64(3), [math.inf])], [1.0, None, 0.5, [3, [None]]]),
    ({"a": np.float64(1.5), 2: np.bool_(True), "b": None}, {"a": 1.5, "2": True, "b": None}),
    (math.nan, None),
    (np.float64(np.inf), None),
])
def test_numbers_become_plain_and_non_finite_null(value, expected):
    out = jsonable(value)
    assert out == expected
    json.dumps(out, allow_nan=False)               # strict JSON


def test_types_and_heading():
    out = jsonable({"n": np.int64(7), "x": np.array([0.5])})
    assert type(out["n"]) is int and type(out["x"][0]) is float
    text = dumps({"seed": 1, "a": np.arange(2.0)}, seed=3)
    assert json.loads(text) == {"tlw_version": __version__, "seed": 3, "a": [0.0, 1.0]}
    with pytest.raises(TypeError, match="complex"):
        jsonable(np.array([1j]))
