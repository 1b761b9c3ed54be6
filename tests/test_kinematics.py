"""Kinematics (the paper eqs 1-22) against independent derivations, and the Fig. 3 table.

References used here, none of which calls the closed forms under test:
positions of B from the intersection of the circles (A, S) and (C, l_BC); velocities by the
complex step of those positions along a smooth S(t); accelerations and angular rates by
central differences; kinematic ratios by finite differences in S and by the law of cosines
at C.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from tlw.plant.errors import ParameterError
from tlw.plant.kinematic_equations import FIELD_UNITS, scalar_kinematics
from tlw.plant.fig3 import FIG3_COLUMNS, fig3_table, fig3_traverse_time_s, plot_fig3
from tlw.plant.kinematics import (KinematicState, solve_kinematics, stroke_limits,
                                  stroke_ratios)
from tlw.plant.params import Geometry, load_params

PAPER = load_params().geometry
# l_BC > l_AC and l_CD < l_BC (D between C and B): exercises the other branch of |l_AC - l_BC|.
OTHER = Geometry(l_ac_m=2.0, l_bc_m=3.0, l_cd_m=1.5, tau_rad=0.3, stroke_min_m=1.5,
                 stroke_max_m=4.5)
TAUS_DEG = [0.0, 70.0, 120.0, -30.0, 200.0]

# (geometry, S0 [m], amplitude [m]) of the test trajectory S(t) = S0 + amp sin(w t); the paper
# case crosses the transmission angle phi = 90 deg (S = sqrt(7) m) where omega1 changes sign.
CASES = [(PAPER, math.sqrt(7.0), 0.6), (OTHER, 3.0, 1.0)]
W_RAD_PER_S = 2.0
T_S = np.linspace(0.0, 3.0, 31)


def _with_tau(geometry: Geometry, tau_deg: float) -> Geometry:
    return dataclasses.replace(geometry, tau_rad=math.radians(tau_deg))


def _trajectory(s0, amp, t):
    """S, S', S'' of S(t) = S0 + amp sin(w t); works for complex t."""
    w = W_RAD_PER_S
    return s0 + amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w**2 * np.sin(w * t)


def _circle_points(g: Geometry, s):
    """B as the intersection of circle (A, S) and circle (C, l_BC) on the clockwise side of
    AC, C, and D on the ray C->B at l_CD. Plain arithmetic and sqrt: valid for complex S."""
    cx, cy = g.l_ac_m * math.cos(g.tau_rad), g.l_ac_m * math.sin(g.tau_rad)
    d = g.l_ac_m
    along = (s**2 - g.l_bc_m**2 + d**2) / (2.0 * d)   # distance from A to the chord foot
    h = np.sqrt(s**2 - along**2 + 0j)                  # half chord
    ux, uy = cx / d, cy / d                            # unit A->C
    bx = along * ux + h * uy                           # foot + h * (AC rotated by -90 deg)
    by = along * uy - h * ux
    dx = cx + g.l_cd_m / g.l_bc_m * (bx - cx)
    dy = cy + g.l_cd_m / g.l_bc_m * (by - cy)
    return bx, by, cx, cy, dx, dy


def _real_points(g, s):
    return [np.real(v) for v in _circle_points(g, np.asarray(s, dtype=float))]


def _complex_step_velocity(g, s0, amp, t):
    """d/dt of B and D by the complex step, exact to rounding (no subtraction)."""
    h = 1e-20
    s, _, _ = _trajectory(s0, amp, t + 1j * h)
    bx, by, _, _, dx, dy = _circle_points(g, s)
    return np.imag(bx) / h, np.imag(by) / h, np.imag(dx) / h, np.imag(dy) / h


def _angles(g, t, s0, amp):
    """alpha1 = direction of A->B, alpha3 = direction of B->C, from circle positions."""
    s, _, _ = _trajectory(s0, amp, t)
    bx, by, cx, cy, _, _ = _real_points(g, s)
    return np.arctan2(by, bx), np.arctan2(cy - by, cx - bx)


def _state(g, s0, amp, t):
    return solve_kinematics(g, *_trajectory(s0, amp, t))


def _interior_strokes(g, n=41, margin=0.03):
    lo, hi = stroke_limits(g)
    return np.linspace(lo + margin * (hi - lo), hi - margin * (hi - lo), n)


@pytest.fixture(params=[(c, tau) for c in CASES for tau in TAUS_DEG],
                ids=[f"{name}-tau{tau:g}" for name in ("paper", "other") for tau in TAUS_DEG])
def case(request):
    (g, s0, amp), tau = request.param
    return _with_tau(g, tau), s0, amp


# --- positions -----------------------------------------------------------------------------

@pytest.mark.parametrize("tau_deg", TAUS_DEG)
@pytest.mark.parametrize("geometry", [PAPER, OTHER], ids=["paper", "other"])
def test_positions_match_circle_intersection(geometry, tau_deg):
    g = _with_tau(geometry, tau_deg)
    s = _interior_strokes(g)
    st = solve_kinematics(g, s)
    bx, by, cx, cy, dx, dy = _real_points(g, s)
    # 1e-11 m: both are O(10 m) double-precision closed forms; arccos 3 % inside the interval
    # ends amplifies rounding by at most ~1/sin(phi) ~ 10.
    for got, want in [(st.x_B, bx), (st.y_B, by), (st.x_C, cx), (st.y_C, cy),
                      (st.x_D, dx), (st.y_D, dy), (st.r_D, np.hypot(dx, dy))]:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11)


@pytest.mark.parametrize("tau_deg", TAUS_DEG)
@pytest.mark.parametrize("geometry", [PAPER, OTHER], ids=["paper", "other"])
def test_loop_closure_eq10_and_link_lengths(geometry, tau_deg):
    g = _with_tau(geometry, tau_deg)
    s = _interior_strokes(g)
    st = solve_kinematics(g, s)
    # eq 10 to 1e-12 m: a sum of three O(5 m) terms, rounding ~ 1e-15 m.
    np.testing.assert_allclose(s * np.cos(st.alpha1) + g.l_bc_m * np.cos(st.alpha3) - st.x_C,
                               0.0, atol=1e-12)
    np.testing.assert_allclose(s * np.sin(st.alpha1) + g.l_bc_m * np.sin(st.alpha3) - st.y_C,
                               0.0, atol=1e-12)
    # Lengths AB, BC, CD and collinearity of B, C, D; same rounding argument.
    np.testing.assert_allclose(np.hypot(st.x_B, st.y_B), s, atol=1e-12)
    np.testing.assert_allclose(np.hypot(st.x_C - st.x_B, st.y_C - st.y_B), g.l_bc_m, atol=1e-12)
    np.testing.assert_allclose(np.hypot(st.x_D - st.x_C, st.y_D - st.y_C), g.l_cd_m, atol=1e-12)
    cross = (st.x_B - st.x_C) * (st.y_D - st.y_C) - (st.y_B - st.y_C) * (st.x_D - st.x_C)
    np.testing.assert_allclose(cross, 0.0, atol=1e-11)
    # eqs 6-9: beta, phi are the triangle's angles at A and B, in (0, pi).
    assert np.all((st.beta > 0) & (st.beta < np.pi) & (st.phi > 0) & (st.phi < np.pi))
    np.testing.assert_allclose(st.alpha1, g.tau_rad - st.beta, atol=1e-15)


# --- velocities and accelerations ----------------------------------------------------------

def test_velocities_match_complex_step(case):
    g, s0, amp = case
    st = _state(g, s0, amp, T_S)
    vbx, vby, vdx, vdy = _complex_step_velocity(g, s0, amp, T_S)
    # 1e-12 m/s: the complex step has no cancellation, the reference is exact to rounding.
    for got, want in [(st.vx_B, vbx), (st.vy_B, vby), (st.vx_D, vdx), (st.vy_D, vdy)]:
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(st.v_D, np.hypot(vdx, vdy), rtol=0, atol=1e-12)


def test_accelerations_match_differentiated_velocity(case):
    g, s0, amp = case
    st = _state(g, s0, amp, T_S)
    h = 1e-5
    plus = _complex_step_velocity(g, s0, amp, T_S + h)
    minus = _complex_step_velocity(g, s0, amp, T_S - h)
    ref = [(p - m) / (2 * h) for p, m in zip(plus, minus)]
    # 1e-8 m/s^2: truncation h^2/6 |v'''| <= 2e-11 * O(100) (1.6e-9 measured at worst, the
    # "other" case near its stroke ends); rounding eps |v| / h ~ 1e-11.
    for got, want in zip([st.ax_B, st.ay_B, st.ax_D, st.ay_D], ref):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-8)
    np.testing.assert_allclose(st.a_D, np.hypot(ref[2], ref[3]), rtol=0, atol=1e-8)
    assert np.ptp(st.a_D) > 0.1        # the trajectory really accelerates


def test_angular_rates_match_numerical_derivatives_of_angles(case):
    g, s0, amp = case
    st = _state(g, s0, amp, T_S)
    h1 = 1e-5
    a1p, a3p = _angles(g, T_S + h1, s0, amp)
    a1m, a3m = _angles(g, T_S - h1, s0, amp)
    # Angles from arctan2 jump by 2 pi; the differences are taken modulo 2 pi.
    wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    # 1e-8 rad/s: truncation h^2/6 |alpha'''| ~ 1e-10 * O(10), rounding eps/h ~ 1e-11.
    np.testing.assert_allclose(st.omega1, wrap(a1p - a1m) / (2 * h1), rtol=0, atol=1e-8)
    np.testing.assert_allclose(st.omega3, wrap(a3p - a3m) / (2 * h1), rtol=0, atol=1e-8)
    h2 = 1e-3
    a1p, a3p = _angles(g, T_S + h2, s0, amp)
    a10, a30 = _angles(g, T_S, s0, amp)
    a1m, a3m = _angles(g, T_S - h2, s0, amp)
    # 1e-5 rad/s^2: truncation h^2/12 |alpha''''| ~ 1e-7 * O(10), rounding eps/h^2 ~ 1e-9.
    np.testing.assert_allclose(st.epsilon1, (wrap(a1p - a10) - wrap(a10 - a1m)) / h2**2,
                               rtol=0, atol=1e-5)
    np.testing.assert_allclose(st.epsilon3, (wrap(a3p - a30) - wrap(a30 - a3m)) / h2**2,
                               rtol=0, atol=1e-5)
    # And the state's own angles agree with the geometric ones (modulo 2 pi).
    np.testing.assert_allclose(wrap(st.alpha1 - a10), 0.0, atol=1e-11)
    np.testing.assert_allclose(wrap(st.alpha3 - a30), 0.0, atol=1e-11)


def test_printed_auxiliary_a_is_wrong_and_corrected_one_is_right():
    """Erratum: the printed `a` under eq 16 ends in -l_BC w3^2 sin(a3); eq 12 gives cos(a3)."""
    g, s0, amp = CASES[0]
    t = np.array([0.3, 1.1, 2.0])
    st = _state(g, s0, amp, t)
    s, sd, sdd = _trajectory(s0, amp, t)
    c1, s1, c3, s3 = (np.cos(st.alpha1), np.sin(st.alpha1), np.cos(st.alpha3),
                      np.sin(st.alpha3))
    w1, w3, l = st.omega1, st.omega3, g.l_bc_m
    common = sdd * c1 - 2 * sd * w1 * s1 - s * w1**2 * c1
    b = sdd * s1 + 2 * sd * w1 * c1 - s * w1**2 * s1 - l * w3**2 * s3
    eps3 = lambda a: (a * c1 + b * s1) / (l * (c1 * s3 - s1 * c3))  # noqa: E731, eq 16
    h = 1e-3
    a3 = [_angles(g, t + k * h, s0, amp)[1] for k in (1, 0, -1)]
    ref = (a3[0] - 2 * a3[1] + a3[2]) / h**2
    # Same 1e-5 rad/s^2 as the angular-rate test; the printed form misses by ~1e-2.
    np.testing.assert_allclose(eps3(common - l * w3**2 * c3), ref, atol=1e-5)
    assert np.max(np.abs(eps3(common - l * w3**2 * s3) - ref)) > 1e-3


def test_speed_of_D_is_l_cd_abs_omega3():
    g = PAPER
    s = np.array([2.1, 2.6, 3.1])
    for rate in (0.3, -0.3):
        st = solve_kinematics(g, s, rate, 0.7)
        # eq 20 as a magnitude; 1e-15 relative: one product and one hypot.
        np.testing.assert_allclose(st.v_D, g.l_cd_m * np.abs(st.omega3), rtol=1e-14)
        assert np.all(st.v_D > 0)
        assert np.all(np.sign(st.omega3) == np.sign(rate))


# --- kinematic ratios ----------------------------------------------------------------------

@pytest.mark.parametrize("tau_deg", TAUS_DEG)
@pytest.mark.parametrize("geometry", [PAPER, OTHER], ids=["paper", "other"])
def test_stroke_ratios_match_finite_differences(geometry, tau_deg):
    g = _with_tau(geometry, tau_deg)
    s = _interior_strokes(g, margin=0.05)
    r = stroke_ratios(g, s)
    h = 1e-6

    def angles(x):
        bx, by, cx, cy, _, _ = _real_points(g, x)
        return np.unwrap(np.arctan2(by, bx)), np.arctan2(cy - by, cx - bx)

    (a1p, a3p), (a1m, a3m) = angles(s + h), angles(s - h)
    wrap = lambda x: (x + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    # 1e-8 rad/m: truncation h^2/6 |k''| ~ 1e-12 * O(100) near the ends, rounding eps/h ~ 1e-10.
    np.testing.assert_allclose(r.k1, wrap(a1p - a1m) / (2 * h), rtol=0, atol=1e-8)
    np.testing.assert_allclose(r.k3, wrap(a3p - a3m) / (2 * h), rtol=0, atol=1e-8)
    # Law of cosines at C: d(gamma)/dS = S / (l_AC l_BC sin gamma), and alpha3 turns with gamma.
    cos_g = (g.l_ac_m**2 + g.l_bc_m**2 - s**2) / (2 * g.l_ac_m * g.l_bc_m)
    np.testing.assert_allclose(r.k3, s / (g.l_ac_m * g.l_bc_m * np.sqrt(1 - cos_g**2)),
                               rtol=1e-12)      # two closed forms, rounding only
    rp, rm = stroke_ratios(g, s + h), stroke_ratios(g, s - h)
    # 1e-6 rad/m^2 relative to O(1-100) values: same truncation/rounding budget as above.
    np.testing.assert_allclose(r.dk1_dS, (rp.k1 - rm.k1) / (2 * h), rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(r.dk3_dS, (rp.k3 - rm.k3) / (2 * h), rtol=1e-7, atol=1e-7)


def test_stroke_ratios_agree_with_solve_kinematics(case):
    """Two implementations: eqs 13-16 against omega = k S', epsilon = k S'' + k' S'^2."""
    g, s0, amp = case
    s, sd, sdd = _trajectory(s0, amp, T_S)
    st, r = solve_kinematics(g, s, sd, sdd), stroke_ratios(g, s)
    # 1e-10: different algebra of the same quantities, rounding only.
    np.testing.assert_allclose(st.omega1, r.k1 * sd, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(st.omega3, r.k3 * sd, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(st.epsilon1, r.k1 * sdd + r.dk1_dS * sd**2, rtol=1e-10,
                               atol=1e-12)
    np.testing.assert_allclose(st.epsilon3, r.k3 * sdd + r.dk3_dS * sd**2, rtol=1e-10,
                               atol=1e-12)
    np.testing.assert_allclose(r.k3, 1.0 / (g.l_bc_m * np.sin(st.phi)), rtol=1e-14)


def test_k3_couples_power_consistently():
    """Virtual work: force F on the cylinder times S' equals moment F/k3 times omega3."""
    st = solve_kinematics(PAPER, 2.3, 0.25)
    r = stroke_ratios(PAPER, 2.3)
    force_n = 1.0e4
    assert float(force_n / r.k3 * st.omega3) == pytest.approx(force_n * 0.25, rel=1e-14)


# --- the scalar path (plain floats, no numpy) ----------------------------------------------

def test_scalar_kinematics_equals_the_array_path(case):
    g, s0, amp = case
    s, sd, sdd = _trajectory(s0, amp, T_S)
    arrays = solve_kinematics(g, s, sd, sdd)
    for i in range(0, len(T_S), 5):
        state = scalar_kinematics(g, float(s[i]), float(sd[i]), float(sdd[i]))
        assert set(state) == {f.name for f in dataclasses.fields(KinematicState)} == set(FIELD_UNITS)
        for name, value in state.items():
            assert type(value) is float
            # The same expressions on IEEE doubles: libm and numpy's loops may differ by an ulp.
            assert value == pytest.approx(float(getattr(arrays, name)[i]), rel=1e-13, abs=1e-13)


@pytest.mark.parametrize("kw, match", [
    ({"stroke_m": 7.0}, r"open interval \(1, 7\) m"),
    ({"stroke_m": math.nan}, "stroke_m: expected a finite value"),
    ({"stroke_rate_m_per_s": math.inf}, "stroke_rate_m_per_s: expected a finite value"),
    ({"stroke_accel_m_per_s2": "fast"}, "stroke_accel_m_per_s2: expected a real number")])
def test_scalar_kinematics_refuses_what_the_array_path_refuses(kw, match):
    with pytest.raises(ParameterError, match=match):
        scalar_kinematics(PAPER, **{"stroke_m": 2.5, **kw})


# --- validation, immutability, exports -----------------------------------------------------

@pytest.mark.parametrize("bad", [1.0, 7.0, 0.5, 7.5, -3.0])
def test_stroke_outside_open_interval_raises_one_line_message(bad):
    with pytest.raises(ParameterError) as info:
        solve_kinematics(PAPER, bad)
    msg = str(info.value)
    assert "\n" not in msg
    assert "(1, 7) m" in msg and f"got {bad:g} m" in msg
    with pytest.raises(ParameterError, match=r"open interval \(1, 7\) m"):
        stroke_ratios(PAPER, bad)


def test_bad_element_of_array_is_located():
    with pytest.raises(ParameterError, match=r"got 7\.2 m at index \[2\]"):
        solve_kinematics(PAPER, [2.0, 3.0, 7.2, 4.0])


@pytest.mark.parametrize("kw", [{"stroke_m": math.nan}, {"stroke_m": [2.0, math.inf]},
                                {"stroke_rate_m_per_s": math.nan},
                                {"stroke_accel_m_per_s2": -math.inf}])
def test_non_finite_input_raises(kw):
    args = {"stroke_m": 2.5, **kw}
    name = next(iter(kw))
    with pytest.raises(ParameterError, match=rf"^{name}: expected finite values"):
        solve_kinematics(PAPER, **args)


def test_non_broadcasting_inputs_raise():
    with pytest.raises(ParameterError, match="do not broadcast"):
        solve_kinematics(PAPER, [2.0, 2.5, 3.0], [0.1, 0.2])


def test_state_is_immutable_and_owns_its_arrays():
    s = np.array([2.2, 2.8])
    st = solve_kinematics(PAPER, s, 0.1)
    s[0] = 3.0
    assert st.x_B[0] == pytest.approx(solve_kinematics(PAPER, 2.2, 0.1).x_B)
    with pytest.raises(ValueError):
        st.x_B[0] = 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        st.v_D = np.zeros(2)
    r = stroke_ratios(PAPER, s)
    with pytest.raises(ValueError):
        r.k3[0] = 0.0


def test_broadcasting_and_exports():
    fields = [f.name for f in dataclasses.fields(KinematicState)]
    assert len(fields) == 25
    scalar = solve_kinematics(PAPER, 2.5, 0.2, 0.01)
    assert scalar.shape == () and scalar.x_B.shape == ()
    d = scalar.to_dict()
    assert list(d) == fields and all(type(v) is float for v in d.values())
    assert json.loads(json.dumps(d)) == d
    rates = np.linspace(-0.3, 0.3, 5)
    vec = solve_kinematics(PAPER, 2.5, rates)
    assert vec.shape == (5,) and vec.x_C.shape == (5,)
    np.testing.assert_array_equal(vec.x_B, np.full(5, scalar.x_B))   # position ignores S'
    one = solve_kinematics(PAPER, 2.5, rates[1])
    assert vec.omega3[1] == one.omega3
    frame = vec.to_pandas()
    assert isinstance(frame, pd.DataFrame) and list(frame.columns) == fields and len(frame) == 5
    assert isinstance(vec.to_dict()["v_D"], list)
    assert len(scalar.to_pandas()) == 1
    with pytest.raises(ValueError, match="1-D"):
        solve_kinematics(PAPER, np.full((2, 2), 2.5)).to_pandas()


# --- Fig. 3 --------------------------------------------------------------------------------

def test_fig3_table_covers_the_stroke_at_constant_speed():
    table = fig3_table(PAPER)
    assert table.shape == (201, 7) and tuple(table.columns) == FIG3_COLUMNS
    rate = 0.33e-3 / 1.14e-3                           # eq 4
    t_end = PAPER.delta_stroke_m / rate
    assert t_end == pytest.approx(4.1455, abs=1e-4)    # not the printed 10 s
    assert table.attrs["traverse_time_s"] == pytest.approx(t_end, rel=1e-14)
    assert fig3_traverse_time_s(PAPER) == pytest.approx(t_end, rel=1e-14)
    assert np.all(np.diff(table["time_s"]) > 0) and np.all(np.diff(table["stroke_m"]) > 0)
    assert table["stroke_m"].iloc[0] == PAPER.stroke_min_m
    assert table["stroke_m"].iloc[-1] == PAPER.stroke_max_m
    assert table["time_s"].iloc[-1] == pytest.approx(t_end, rel=1e-14)
    np.testing.assert_allclose(np.diff(table["stroke_m"]) / np.diff(table["time_s"]), rate,
                               rtol=1e-9)              # differences of O(1) numbers
    # The end point moves away from A as the link CD is lifted.
    assert np.all(np.diff(table["r_D_m"]) > 0)
    # v_D = l_CD k3 S' (eq 14, eq 20); a_D from eq 22 with S'' = 0 is the whole of a_D.
    k3 = stroke_ratios(PAPER, table["stroke_m"].to_numpy()).k3
    np.testing.assert_allclose(table["v_D_m_per_s"], PAPER.l_cd_m * k3 * rate, rtol=1e-12)
    np.testing.assert_allclose(table["alpha1_deg"], np.degrees(table["alpha1_rad"]), rtol=1e-15)
    # alpha1 is stationary where phi = 90 deg, S = sqrt(l_AC^2 - l_BC^2); the default stroke
    # lies below that point, so alpha1 falls monotonically and Fig. 3 is single-valued.
    assert PAPER.stroke_max_m < math.sqrt(7.0)
    assert np.all(np.diff(table["alpha1_rad"]) < 0)


@pytest.mark.parametrize("kw, match", [({"n_points": 1}, "n_points"),
                                       ({"flow_m3_per_s": 0.0}, "flow_m3_per_s"),
                                       ({"area_m2": -1.0}, "area_m2")])
def test_fig3_table_rejects_bad_arguments(kw, match):
    with pytest.raises(ParameterError, match=match):
        fig3_table(PAPER, **kw)


def test_plot_fig3_returns_three_labelled_axes():
    fig = plot_fig3(fig3_table(PAPER, n_points=21))
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 3
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "[m]" in labels[0] and "[m/s]" in labels[1] and "[m/s$^2$]" in labels[2]
    assert "[deg]" in fig.axes[-1].get_xlabel()
    x_first = fig.axes[0].lines[0].get_xdata()
    np.testing.assert_allclose(x_first, fig3_table(PAPER, n_points=21)["alpha1_deg"])
    with pytest.raises(ValueError, match="missing"):
        plot_fig3(pd.DataFrame({"alpha1_deg": [1.0, 2.0]}))
