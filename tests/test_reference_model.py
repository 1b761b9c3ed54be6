"""Two independent implementations of the plant agree: compiled model vs plain-Python reference.

``benchmarks/reference_model.py`` was written from the model's written specification only
(valve bridge with regularised square-root edges, pipes, chambers with cavitation, the link's
Lagrangian with the stroke as coordinate), without reading the compiled model. These tests
compare it with :mod:`tlw.plant.model` derivative by derivative and with
:func:`tlw.plant.simulate.simulate` along whole runs. Its geometry is checked on its own
against finite differences of the triangle's positions.
"""

import importlib.util
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from tlw.plant import load_params
from tlw.plant.layout import pack
from tlw.plant.model import rhs
from tlw.plant.operating import steady_state
from tlw.plant.simulate import simulate

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "reference_model.py"
# benchmarks/ is not a package: load the module from its file (registered first, as its
# dataclasses look their module up in sys.modules).
_SPEC = importlib.util.spec_from_file_location("tlw_benchmarks_reference_model", _PATH)
ref = sys.modules.setdefault(_SPEC.name, importlib.util.module_from_spec(_SPEC))
_SPEC.loader.exec_module(ref)

PARAMS = load_params()
RATE_HZ = 1000.0


def _positions(s, p):
    """Joint B reached from A (along alpha1) and from C (back along alpha3), and alpha1, alpha3."""
    g = p.geometry
    _, _, _, a3 = ref.geometry_terms(s, p)
    cos_beta = (s * s + g.l_ac_m ** 2 - g.l_bc_m ** 2) / (2.0 * s * g.l_ac_m)
    a1 = g.tau_rad - math.acos(cos_beta)
    c = np.array([math.cos(g.tau_rad), math.sin(g.tau_rad)]) * g.l_ac_m
    b_from_a = s * np.array([math.cos(a1), math.sin(a1)])
    b_from_c = c - g.l_bc_m * np.array([math.cos(a3), math.sin(a3)])
    return b_from_a, b_from_c, a1, a3


@pytest.mark.parametrize("s", [1.45, 1.8, 2.2, 2.55, 3.5])
def test_geometry_closes_and_ratios_match_finite_differences(s):
    b_a, b_c, _, _ = _positions(s, PARAMS)
    # The two routes to B agree to rounding (lengths of a few metres).
    np.testing.assert_allclose(b_a, b_c, rtol=0, atol=1e-12)
    h = 1e-5   # central differences: truncation ~h^2 f''' ~ 1e-10, rounding ~eps/h ~ 1e-11
    _, _, a1_p, a3_p = _positions(s + h, PARAMS)
    _, _, a1_m, a3_m = _positions(s - h, PARAMS)
    k1, k3, dk3, _ = ref.geometry_terms(s, PARAMS)
    dk3_fd = (ref.geometry_terms(s + h, PARAMS)[1] - ref.geometry_terms(s - h, PARAMS)[1]) / (2 * h)
    # rtol 1e-7: two orders above the finite-difference error bound.
    assert (a1_p - a1_m) / (2 * h) == pytest.approx(k1, rel=1e-7, abs=1e-9)
    assert (a3_p - a3_m) / (2 * h) == pytest.approx(k3, rel=1e-7)
    assert dk3_fd == pytest.approx(dk3, rel=1e-7, abs=1e-9)


@pytest.mark.parametrize("variant", ["paper", "payload_200kg", "stroke_capacity", "no_pipes"])
def test_rhs_matches_compiled_model_at_random_states(variant):
    p = {
        "paper": PARAMS,
        "payload_200kg": PARAMS.with_load(payload_kg=200.0, external_force_N=500.0),
        "stroke_capacity": PARAMS.replace("chambers", capacity_model="stroke"),
        "no_pipes": PARAMS.replace("pipes", resistance_1_Pa_s_per_m3=0.0,
                                   resistance_2_Pa_s_per_m3=0.0),
    }[variant]
    pv = pack(p)
    rng = np.random.default_rng(20240611)
    # Strokes past both end stops, rates through the Coulomb band, pressures from below
    # absolute zero (cavitation) to the supply, commands past saturation and in the dead zone.
    for _ in range(200):
        y = np.array([rng.uniform(1.35, 2.65), rng.uniform(-0.3, 0.3),
                      rng.uniform(-1.2e5, 1.0e7), rng.uniform(-1.2e5, 1.0e7)])
        u = rng.choice([rng.uniform(-12.0, 12.0), rng.uniform(-0.3, 0.3)])
        mine = np.array(ref.reference_rhs(0.0, y, u, p))
        dy = np.zeros(6)
        rhs(np.r_[y, 0.0, 0.0], u, pv, dy)
        # rtol 1e-9: the port-pressure root is solved to 1e-6 Pa; atol covers rates near 0
        # (1e-2 Pa/s is the root tolerance over the pipe resistance and the capacity).
        bound = 1e-9 * np.abs(dy[:4]) + np.array([1e-12, 1e-9, 1e-2, 1e-2])
        assert np.all(np.abs(mine - dy[:4]) <= bound), (
            f"state {y}, command {u} V: reference {mine}, compiled {dy[:4]}")


def test_reference_rejects_spool_dynamics():
    p = PARAMS.replace("valve", spool_model="first")
    with pytest.raises(NotImplementedError, match="spool model 'none'.*'first'"):
        ref.reference_rhs(0.0, [1.8, 0.0, 2e6, 2e6], 1.0, p)
    with pytest.raises(NotImplementedError, match="spool model 'none'"):
        ref.simulate_reference(p, np.zeros(10), RATE_HZ, [1.8, 0.0, 2e6, 2e6])


def _scenario(name):
    t = np.arange(1000) / RATE_HZ
    if name == "step_2V":           # extending step from holding at S = 1.8 m
        return PARAMS, 1.8, np.where(t < 0.05, 0.0, 2.0)
    if name == "sine_0.8V":         # slow sine, command changes every sample
        return PARAMS, 2.0, 0.8 * np.sin(2 * np.pi * 2.0 * t)
    if name == "retract_200kg":     # retracting step with a payload at D
        return PARAMS.with_load(payload_kg=200.0), 2.2, np.where(t < 0.05, 0.0, -1.5)
    raise KeyError(name)


# Max |difference| / range of each state. The reference (LSODA, rtol 1e-10) dominates the
# difference: the compiled dp45 run at rtol 1e-10 moves by < 1e-9 against rtol 1e-12, while
# LSODA restarts at every change of the command (every sample for the sine). Observed:
# steps <= 1.6e-9, sine 1.2e-7; the bounds leave a margin of about ten.
TOLERANCE = {"step_2V": 2e-8, "sine_0.8V": 1e-6, "retract_200kg": 2e-8}


@pytest.mark.parametrize("name", list(TOLERANCE))
def test_simulation_matches_compiled_simulator(name):
    p, s0, u = _scenario(name)
    y0 = steady_state(p, s0, 0.0).state()
    compiled = simulate(p, u, sample_rate_Hz=RATE_HZ, initial=y0, rtol=1e-10,
                        method="dp45").states[:, :4]
    mine = ref.simulate_reference(p, u, RATE_HZ, y0, rtol=1e-10)
    assert mine.shape == compiled.shape == (u.size, 4)
    span = compiled.max(axis=0) - compiled.min(axis=0)
    assert np.all(span > 0), f"{name}: a state does not move, the check would be empty"
    rel = np.abs(mine - compiled).max(axis=0) / span
    assert np.all(rel < TOLERANCE[name]), (
        f"{name}: max |reference - compiled| / range per state [S, S', p1, p2] = {rel}, "
        f"expected < {TOLERANCE[name]}")
