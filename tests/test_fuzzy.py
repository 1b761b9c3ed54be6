"""Fuzzy PD controller (tlw.design.fuzzy).

References: MacVicar-Whelan, Int. J. Man-Machine Studies 8 (1976) (the diagonal rule table);
Passino & Yurkovich, Fuzzy Control (1998), ch. 2 (min-max inference, centroid, Takagi-Sugeno);
Van Broekhoven & De Baets, IEEE Trans. Fuzzy Syst. 17(5) (2009) (min-max-centroid models need
not be monotone). Closed form: a zero-order Sugeno system with product AND and triangular sets
on a uniform partition is the bilinear interpolation of its rule table on the set peaks, i.e.
``E + DE`` for the diagonal table wherever no rule of the cell is clipped.

Nonlinear plant (10 mm step at 2.0 m, 1 ms, stroke quantised to 0.5 um; fuzzy PD of slope
kp = 3 V/m, kd = 0.05 V s/m at the origin, saturating at 0.15 V), measured: target first reached after
2.4 / 2.9 s, IAE 9.4 / 10.2 mm s over 4 s, overshoot 22 / 13 %, final offset -2.2 / -1.3 mm (nominal /
twice the inflated mass), steady (0.08 / 0.01 mm peak to peak over the last 2 s). The offset is
what the physics predicts: the holding command (-9.1 / -5.4 mV after the dead-zone inverse) over
kp, within the friction's stick band Fc / K_h = 1.6 mm. "High accuracy of positioning is difficult
to obtain" (the paper, Sec. 4) holds: the offset is 4000 encoder quanta.
"""

import json

import numpy as np
import pytest
from matplotlib.figure import Figure
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import brentq

from tlw.design.base import DesignError
from tlw.design.fuzzy import FuzzyPD, diagonal_rule_table
from tlw.plant.integrate import make_stepper
from tlw.plant.layout import pack
from tlw.plant.operating import steady_state
from tlw.plant.params import load_params

KINDS = [(n, m, i) for n in (5, 7) for m in ("triangular", "gaussian")
         for i in ("mamdani-min-max", "sugeno")]


def _unit(**kw):
    """Scales of 1 so that the physical and the normalised surfaces coincide."""
    return FuzzyPD(error_scale_m=1.0, rate_scale_m_per_s=1.0, output_scale_V=1.0,
                   sample_time_s=1e-3, dead_zone=False, **kw)


@pytest.fixture(scope="module")
def controllers():
    return {k: _unit(n_sets=k[0], membership=k[1], inference=k[2]) for k in KINDS}


def test_rule_table_is_the_diagonal_table():
    t = diagonal_rule_table(5)
    # Rows NB..PB of the error, columns NB..PB of the rate: MacVicar-Whelan's diagonal table.
    assert t.tolist() == [[0, 0, 0, 1, 2], [0, 0, 1, 2, 3], [0, 1, 2, 3, 4], [1, 2, 3, 4, 4],
                          [2, 3, 4, 4, 4]]
    t7 = diagonal_rule_table(7)
    assert np.all(t7 + t7[::-1, ::-1] == 6) and np.all(np.diag(t7[:, ::-1]) == 3)


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: "-".join(map(str, k)))
def test_surface_odd_zero_at_origin_and_monotone(controllers, kind):
    e, de, u = controllers[kind].control_surface()
    # Odd symmetry and the zero at the origin hold by construction of sets and table; what is
    # left is round-off of sums of ~600 terms: 1e-12.
    np.testing.assert_allclose(u + u[::-1, ::-1], 0.0, atol=1e-12)
    assert abs(u[e.size // 2, de.size // 2]) < 1e-12
    de_e, de_d = np.diff(u, axis=0).min(), np.diff(u, axis=1).min()
    if kind[2] == "sugeno":
        # Weighted averages of increasing singletons with shifting weights: non-decreasing
        # (round-off only).
        assert de_e > -1e-12 and de_d > -1e-12
    else:
        # Min-max-centroid is not monotone in general; measured dips 0.55-0.77 % of the scale.
        assert -1e-2 < min(de_e, de_d) < 0.0
    # Along the error axis the command spans the full range (triangles: a lone NB / PB at the
    # edges) or most of it (Gaussian: the neighbours' tails fire too; measured 1.58-1.86).
    span = u[-1, de.size // 2] - u[0, de.size // 2]
    assert span == pytest.approx(2.0, abs=1e-12) if kind[1] == "triangular" else 1.5 < span < 2.0


@pytest.mark.parametrize("n", [5, 7])
def test_sugeno_triangular_is_the_bilinear_rule_table(controllers, n):
    # Closed form (module docstring): the bilinear interpolation of the table's output peaks on
    # the set lattice (scipy's RegularGridInterpolator: an independent implementation), which
    # is E + DE wherever no rule of the cell is clipped.
    e, de, u = controllers[n, "triangular", "sugeno"].control_surface()
    peaks = np.linspace(-1, 1, n)
    table = RegularGridInterpolator((peaks, peaks), peaks[diagonal_rule_table(n)])
    E, DE = np.meshgrid(e, de, indexing="ij")
    np.testing.assert_allclose(u, table(np.stack([E, DE], axis=-1)), atol=1e-12)
    inner = np.abs(E) + np.abs(DE) <= 2.0 / (n - 1) + 1e-12
    np.testing.assert_allclose(u[inner], (E + DE)[inner], atol=1e-12)


@pytest.mark.parametrize("inference", ["mamdani-min-max", "sugeno"])
def test_output_saturates_at_output_scale(inference):
    f = FuzzyPD(error_scale_m=0.02, rate_scale_m_per_s=0.1, output_scale_V=0.15,
                sample_time_s=1e-3, inference=inference, dead_zone=False)
    # A lone PB (E = 1 with DE = 0 or 1) gives exactly the scale; beyond the universe the
    # inputs are clipped. 1e-12: the centroid of a symmetric triangle on a symmetric grid.
    for e, de in ((0.02, 0.0), (0.02, 0.1), (1.0, 5.0)):
        assert f.infer(e, de) == pytest.approx(0.15, abs=1e-12)
        assert f.surface_at(e, de) == pytest.approx(0.15, abs=1e-12)
        assert f.infer(-e, -de) == pytest.approx(-0.15, abs=1e-12)
    assert f.step(10.0, np.array([0.0, 0.0, 0.0])) == pytest.approx(0.15, abs=1e-12)
    _, _, u = f.control_surface()
    assert np.abs(u).max() <= 0.15 + 1e-12


@pytest.mark.parametrize("kind", KINDS, ids=lambda k: "-".join(map(str, k)))
def test_interpolation_matches_direct_inference(controllers, kind):
    f = controllers[kind]
    e, de, u = f.control_surface()
    idx = np.random.default_rng(1).integers(0, e.size, size=(200, 2))
    at_grid = np.array([f.surface_at(e[i], de[j]) for i, j in idx])
    # At the grid points the bilinear weights are 0/1: the stored inference itself.
    np.testing.assert_allclose(at_grid, f.infer(e[idx[:, 0]], de[idx[:, 1]]), atol=1e-12)
    pts = np.random.default_rng(2).uniform(-1, 1, size=(2000, 2))
    err = np.abs(np.array([f.surface_at(a, b) for a, b in pts]) - f.infer(pts[:, 0], pts[:, 1]))
    if kind[1:] == ("triangular", "sugeno"):
        assert err.max() < 1e-12          # bilinear between set peaks, which are grid lines
    else:
        # Measured on 97 x 97: max 0.6 % (Mamdani's kinks inside cells), rms 0.05 %.
        assert err.max() < 1e-2 and np.sqrt(np.mean(err ** 2)) < 1e-3


def test_rate_is_a_filtered_difference_of_the_measurement():
    f = FuzzyPD(error_scale_m=1.0, rate_scale_m_per_s=1.0, output_scale_V=1.0,
                sample_time_s=1e-3, inference="sugeno", rate_filter_time_s=0.01, dead_zone=False)
    a = 0.01 / 0.011
    y = 1e-3 * np.arange(5)            # a ramp of 1 m/s: de = -1 m/s, reached as 1 - a^k
    us = [f.step(0.0, np.array([yi, 0.0, 0.0])) for yi in y]
    # Sugeno-triangular: u = E + DE exactly inside the box (the closed form above).
    expected = [-yi - (1 - a ** k) for k, yi in enumerate(y)]
    np.testing.assert_allclose(us, expected, atol=1e-12)


def test_pd_gains_and_integral():
    f = FuzzyPD.from_pd_gains(3.0, 0.05, output_scale_V=0.15, sample_time_s=1e-3,
                              inference="sugeno", dead_zone=False)
    assert f.error_scale_m == pytest.approx(0.05) and f.rate_scale_m_per_s == pytest.approx(3.0)
    assert f.step(1e-3, np.array([0.0, 0.0, 0.0])) == pytest.approx(3e-3, rel=1e-12)
    g = FuzzyPD(error_scale_m=1.0, rate_scale_m_per_s=1.0, output_scale_V=1.0, sample_time_s=1e-3,
                inference="sugeno", integral=True, integral_gain_V_per_m_s=10.0, dead_zone=False)
    us = [g.step(0.1, np.array([0.0, 0.0, 0.0])) for _ in range(3)]
    np.testing.assert_allclose(us, [0.1, 0.101, 0.102], rtol=1e-12)   # + ki h e per sample


def test_settings_validated():
    base = dict(error_scale_m=0.01, rate_scale_m_per_s=0.1, output_scale_V=1.0, sample_time_s=1e-3)
    with pytest.raises(DesignError, match="n_sets: expected 5 or 7, got 6"):
        FuzzyPD(**base, n_sets=6)
    with pytest.raises(DesignError, match="inference: expected one of"):
        FuzzyPD(**base, inference="tsukamoto")
    with pytest.raises(DesignError, match="defuzz: expected 'centroid'"):
        FuzzyPD(**base, defuzz="mom")
    with pytest.raises(DesignError, match="error_scale_m: expected a positive scale, got 0"):
        FuzzyPD(**{**base, "error_scale_m": 0.0})
    with pytest.raises(DesignError, match="set integral=True"):
        FuzzyPD(**base, integral_gain_V_per_m_s=1.0)
    with pytest.raises(DesignError, match="grid_points: expected an odd integer >= 3, got 100"):
        FuzzyPD(**base, grid_points=100)


def test_describe_and_plot():
    f = FuzzyPD(error_scale_m=0.01, rate_scale_m_per_s=0.1, output_scale_V=1.0,
                sample_time_s=1e-3, n_sets=7)
    d = json.loads(json.dumps(f.describe()))
    assert d["labels"] == ["NB", "NM", "NS", "ZE", "PS", "PM", "PB"] and len(d["rule_table"]) == 7
    fig = f.plot_surface()
    assert isinstance(fig, Figure) and fig.axes[0].get_xlabel() == "error e [mm]"


# ------------------------------------------------------------------------ the nonlinear plant
def _closed_loop(ctrl, params, ref_m, duration_s, stroke0=2.0):
    q = params.stand.position_quantum_m
    step = make_stepper()
    x = steady_state(params, stroke0).state()
    pv = pack(params)
    ys = np.empty(int(round(duration_s / 1e-3)))
    for k in range(ys.size):
        u = ctrl.step(ref_m, np.array([q * np.round(x[0] / q), x[2], x[3]]))
        x, status = step(x, u, 1e-3, pv, 1e-6)
        if status:
            raise RuntimeError(f"integration failed at sample {k}")
        ys[k] = x[0]
    return ys


@pytest.mark.parametrize("payload_kg", [0.0, 290.625])   # nominal, twice the inflated mass
def test_fuzzy_pd_reaches_the_target_with_the_predicted_offset(payload_kg):
    params = load_params().with_load(payload_kg=payload_kg)
    kp = 3.0
    f = FuzzyPD.from_pd_gains(kp, 0.05, output_scale_V=0.15, sample_time_s=1e-3)
    ys = _closed_loop(f, params, 2.01, 10.0)
    e = 2.01 - ys
    assert np.argmax(ys >= 2.01) < 3500       # reaches the target (measured 2.4 / 2.9 s)
    offset = e[-2000:].mean()
    assert np.ptp(e[-2000:]) < 0.5e-3                # settled (measured 0.08 / 0.01 mm)
    # The offset predicted by physics: holding command (model domain) / kp, +- Fc / K_h.
    hold = brentq(lambda u: steady_state(params, 2.0, u).stroke_rate_m_per_s, -0.32, -0.3001)
    e_hold = (hold + params.valve.dead_zone_V) / kp
    c, ch = params.cylinder, params.chambers
    band = c.coulomb_friction_N / (c.area_1_m2 ** 2 / ch.capacity_1_m3_per_Pa
                                   + c.area_2_m2 ** 2 / ch.capacity_2_m3_per_Pa)
    assert abs(offset - e_hold) < band, (offset, e_hold, band)
    # The paper's finding, measured: the offset is far above the encoder's 0.5 um.
    assert abs(offset) > 1e-3
