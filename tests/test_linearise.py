"""The linearised plant against the nonlinear one, for small perturbations."""

import control
import numpy as np
import pytest

from tlw.plant import load_params
from tlw.plant.errors import ParameterError
from tlw.plant.linearise import linearise
from tlw.plant.simulate import simulate

PARAMS = load_params()
OUTPUTS = ("stroke_m", "stroke_rate_m_per_s", "pressure_1_Pa", "pressure_2_Pa")


def _mismatch(params, stroke, u0, du, n=200):
    """Max |nonlinear - linear| / max |nonlinear| of each output's deviation after a step du."""
    lm = linearise(params, stroke, u0, outputs=OUTPUTS)
    op = lm.operating_point
    u = np.full(n, u0)
    base = simulate(params, u, initial=op, rtol=1e-9)
    u2 = u.copy()
    u2[20:] += du
    pert = simulate(params, u2, initial=op, rtol=1e-9)
    nl = [pert.states[:, i] - base.states[:, i] for i in range(4)]
    lin = control.forced_response(control.c2d(lm.ss, 1e-3, "zoh"), T=np.arange(n) * 1e-3, U=u2 - u).outputs
    return np.array([np.max(np.abs(a - b)) / np.max(np.abs(a)) for a, b in zip(nl, lin)])


@pytest.mark.parametrize("u0", [0.8, -0.8, 2.0])
def test_linear_matches_nonlinear_for_small_steps(u0):
    big = _mismatch(PARAMS, 2.0, u0, 0.1)
    small = _mismatch(PARAMS, 2.0, u0, 0.01)
    # A first-order model: its relative error falls in proportion to the perturbation
    # (measured: 1.5-6 % at 0.1 V, 0.1-0.8 % at 0.01 V). Part of it does not fall: the operating
    # point moves (the piston travels 0.1 m in 0.2 s at 2 V, changing the lever k3), so the
    # ratio is 4-18 rather than 10.
    assert np.all(small < 1e-2)
    assert np.all(big / small > 3)


def test_load_shifts_operating_point_and_model():
    light = linearise(PARAMS, 2.0, 1.0)
    heavy = linearise(PARAMS.with_load(payload_kg=500.0), 2.0, 1.0)
    assert heavy.operating_point.pressure_1_Pa > light.operating_point.pressure_1_Pa
    w = lambda m: np.abs(np.linalg.eigvals(m.ss.A)).max()  # noqa: E731
    assert w(heavy) < w(light)          # more inertia, slower hydraulic mode


def test_objects_and_dead_zone():
    lm = linearise(PARAMS, 2.0, 0.0)
    assert isinstance(lm.ss, control.StateSpace) and isinstance(lm.tf, control.TransferFunction)
    assert lm.ss.nstates == 4 and lm.state_names[0] == "stroke_m"
    # Compensated: the slope through an ideal inverse dead zone; physical: none at a centred valve.
    assert np.abs(lm.ss.B).max() > 0
    assert np.abs(linearise(PARAMS, 2.0, 0.0, dead_zone="physical").ss.B).max() == 0
    # The TF and the SS agree on the DC-free part (compare frequency responses).
    w = np.logspace(0, 2, 7)
    np.testing.assert_allclose(lm.tf(1j * w), lm.ss(1j * w).reshape(-1), rtol=1e-6)
    # Spool dynamics add states.
    assert linearise(PARAMS.replace("valve", spool_model="second"), 2.0, 1.0).ss.nstates == 6


def test_bad_arguments():
    with pytest.raises(ParameterError, match="outputs"):
        linearise(PARAMS, 2.0, 1.0, outputs=("force",))
    with pytest.raises(ParameterError, match="dead_zone"):
        linearise(PARAMS, 2.0, 1.0, dead_zone="maybe")
