"""Physics of the nonlinear plant (eqs 23-32), checked against independent derivations.

The reference quantities here (kinetic and potential energy, lever arms, the square-root
orifice law, flow balances) are written out again in the test or taken from the kinematics
module (eqs 6-22), not from the compiled model, so a slip in the model shows up as a mismatch.
"""

import math

import numpy as np
import pytest
from scipy.integrate import simpson
from scipy.optimize import fsolve

from tlw.plant import load_params
from tlw.plant.errors import ParameterError
from tlw.plant.kinematics import solve_kinematics, stroke_ratios
from tlw.plant.mechanics import GRAVITY_M_PER_S2
from tlw.plant.operating import steady_state
from tlw.plant.simulate import simulate, simulate_batch

PARAMS = load_params()


def _edge(g, dp, dp_t, r_leak):
    """Eq 23 regularised (regRoot) plus laminar leakage, written again from the docs."""
    return g * dp / (dp * dp + dp_t * dp_t) ** 0.25 + dp / r_leak


def _valve_losses(p, r):
    """Power dissipated in the four edges and the two lines [W] along a run."""
    v = p.valve
    xs = r.output("spool_opening")
    pa, pb = r.output("port_pressure_A_Pa"), r.output("port_pressure_B_Pa")
    ps, pt = p.supply.supply_pressure_Pa, p.supply.tank_pressure_Pa
    g = [np.clip(s * xs, 0, 1) / math.sqrt(R) for s, R in zip((1, -1, -1, 1), v.open_resistances)]
    drops = [ps - pa, pa - pt, ps - pb, pb - pt]
    edges = sum(d * _edge(gi, d, v.transition_pressure_Pa, v.leakage_resistance_Pa_s_per_m3)
                for gi, d in zip(g, drops))
    pipes = ((pa - r.pressure_1_Pa) ** 2 / p.pipes.resistance_1_Pa_s_per_m3
             + (pb - r.pressure_2_Pa) ** 2 / p.pipes.resistance_2_Pa_s_per_m3)
    return edges, pipes


def _segment_integral(y, dt, starts):
    """Integral of a signal that is smooth between the command's jumps at ``starts``:
    Simpson's rule inside each segment, the left value over a segment's last interval (the
    sample after it belongs to the next command)."""
    total = 0.0
    for k0, k1 in zip(starts[:-1], starts[1:]):
        total += simpson(y[k0:k1], dx=dt)
        if k1 < len(y):
            total += y[k1 - 1] * dt
    return total


@pytest.mark.parametrize("payload_kg", [0.0, 300.0])
def test_power_balance(payload_kg):
    """Supply power = d/dt(kinetic + potential + compression energy) + all losses."""
    p = PARAMS.with_load(payload_kg=payload_kg)
    # The command is held for long segments: the power jumps where the command does, and a
    # quadrature rule is accurate only between such jumps.
    rate = 20000.0
    seg = int(0.25 * rate)
    u = np.repeat([0.6, -0.5, 0.4, -0.3], seg)
    r = simulate(p, u, sample_rate_Hz=rate, initial_stroke_m=1.9, rtol=1e-10, method="dp45")
    g = p.geometry
    assert g.stroke_min_m < r.stroke_m.min() and r.stroke_m.max() < g.stroke_max_m  # no stop contact
    assert (r.states[:, 2:4] + p.supply.atmospheric_pressure_Pa).min() > 2e5          # no cavitation
    c, link = p.cylinder, p.link
    v = r.stroke_rate_m_per_s
    kin = solve_kinematics(g, r.stroke_m, v, r.stroke_accel_m_per_s2)
    # Energies from the kinematics module (independent of the compiled mechanics).
    e_kin = 0.5 * c.piston_mass_kg * v ** 2 + 0.5 * (link.inertia_kg_m2 + payload_kg * g.l_cd_m ** 2) * kin.omega3 ** 2
    e_pot = link.gravity_moment_N_m * kin.alpha3 + payload_kg * GRAVITY_M_PER_S2 * kin.y_D
    cap = p.chambers
    e_comp = 0.5 * cap.capacity_1_m3_per_Pa * r.pressure_1_Pa ** 2 + 0.5 * cap.capacity_2_m3_per_Pa * r.pressure_2_Pa ** 2
    stored = (e_kin + e_pot + e_comp)[-1] - (e_kin + e_pot + e_comp)[0]
    # Power in from the supply (tank at gauge zero takes nothing back).
    p_in = p.supply.supply_pressure_Pa * r.output("supply_flow_m3_per_s") - p.supply.tank_pressure_Pa * r.output("tank_flow_m3_per_s")
    edges, pipes = _valve_losses(p, r)
    leak = (r.pressure_1_Pa - r.pressure_2_Pa) ** 2 / c.leakage_resistance_Pa_s_per_m3
    friction = (c.viscous_friction_N_s_per_m * v ** 2
                + c.coulomb_friction_N * np.tanh(v / c.coulomb_velocity_m_per_s) * v
                + link.joint_friction_N_m_s * (kin.omega3 - kin.omega1) ** 2)
    dt = 1.0 / rate
    starts = list(range(0, len(u) + 1, seg))
    energy_in = _segment_integral(p_in, dt, starts)
    energy_out = stored + _segment_integral(edges + pipes + leak + friction, dt, starts)
    assert energy_in > 100.0
    # Integration accuracy: rtol 1e-10 and Simpson's rule at 20 kHz leave ~1e-8.
    assert energy_out == pytest.approx(energy_in, rel=1e-6)


def test_node_flows_conserve():
    """Supply flow = tank flow + net flow into the chambers (valve and lines store nothing)."""
    t = np.arange(500) / 1000.0
    r = simulate(PARAMS, 3.0 * np.sin(2 * np.pi * 2 * t), initial_stroke_m=1.8)
    lhs = r.output("supply_flow_m3_per_s") - r.output("tank_flow_m3_per_s")
    rhs = r.output("flow_1_m3_per_s") + r.output("flow_2_m3_per_s")
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)  # port iteration converges to ~1e-3 Pa


def _flow_balance_speed(p, stroke, u):
    """Steady piston speed from eq 23 (pure square root) with lines, leak and the load, solved
    independently of the model's port iteration."""
    v, c, ps = p.valve, p.cylinder, p.supply.supply_pressure_Pa
    xs = math.copysign(max(abs(u) - v.dead_zone_V, 0) / (v.command_max_V - v.dead_zone_V), u)
    r1, r2, r3, r4 = (R / xs ** 2 for R in v.open_resistances)
    rp1, rp2 = p.pipes.resistance_1_Pa_s_per_m3, p.pipes.resistance_2_Pa_s_per_m3
    ratios = stroke_ratios(p.geometry, stroke)
    k1, k3, dk3 = float(ratios.k1), float(ratios.k3), float(ratios.dk3_dS)
    load = p.link.gravity_moment_N_m * k3 + p.load.external_force_N
    inertia = p.link.inertia_kg_m2 + p.load.payload_kg * p.geometry.l_cd_m ** 2
    assert u > 0

    def eqs(z):
        vel, p1, p2 = z[0] * 0.1, z[1] * 1e6, z[2] * 1e6
        q1 = c.area_1_m2 * vel + (p1 - p2) / c.leakage_resistance_Pa_s_per_m3
        q2 = c.area_2_m2 * vel + (p1 - p2) / c.leakage_resistance_Pa_s_per_m3
        pa = p1 + rp1 * q1
        pb = p2 - rp2 * q2
        fric = (c.viscous_friction_N_s_per_m + p.link.joint_friction_N_m_s * (k3 - k1) ** 2) * vel + c.coulomb_friction_N
        # Lagrange with M(S) = m + I k3^2: at a frozen stroke 1/2 M' v^2 = I k3 k3' v^2 remains.
        centripetal = inertia * k3 * dk3 * vel ** 2
        return [(math.sqrt(max(ps - pa, 0) / r1) - q1) * 1e4, (math.sqrt(max(pb, 0) / r4) - q2) * 1e4,
                (c.area_1_m2 * p1 - c.area_2_m2 * p2 - fric - load - centripetal) / 1e3]
    z = fsolve(eqs, [3.0, 5.0, 3.0], xtol=1e-12)
    return z[0] * 0.1


@pytest.mark.parametrize("u", [1.5, 4.0])
def test_steady_speed_matches_flow_balance(u):
    s = 1.8
    op = steady_state(PARAMS, s, u)
    # Leakage of the closed edges and the regularisation shift the speed by far less than 0.5 %.
    assert op.stroke_rate_m_per_s == pytest.approx(_flow_balance_speed(PARAMS, s, u), rel=5e-3)
    # The simulated run from rest settles on it too (measured as it passes s).
    r = simulate(PARAMS, np.full(2000, u), initial_stroke_m=1.45)
    k = int(np.searchsorted(r.stroke_m, s))
    assert r.stroke_rate_m_per_s[k] == pytest.approx(op.stroke_rate_m_per_s, rel=5e-3)


def test_gravity_equilibrium():
    """With a leak-free closed valve the piston settles where the cylinder force balances the
    gravity moment and payload through the real lever arm l_BC sin(phi)."""
    p = (PARAMS.with_load(payload_kg=400.0)
         .replace("valve", leakage_resistance_Pa_s_per_m3=1e25)
         .replace("cylinder", leakage_resistance_Pa_s_per_m3=1e25))
    y0 = steady_state(PARAMS, 2.0, 0.0).state()
    # The regularised Coulomb friction (slope SE_q / v_c) makes the last approach an
    # overdamped creep with a time constant of about 1.6 s: run 25 s. The velocity that is
    # left is the integrator's absolute tolerance (rtol x 1 m/s); the friction it leaves,
    # SE_q tanh(v / v_c) < 0.1 N, is far below the 1e-4 of the load checked below.
    r = simulate(p, np.zeros(25000), initial=y0, rtol=1e-8)
    s = r.stroke_m[-1]
    assert abs(r.stroke_rate_m_per_s[-1]) < 1e-7
    kin = solve_kinematics(p.geometry, s)
    lever = p.geometry.l_bc_m * math.sin(float(kin.phi))
    torque = p.link.gravity_moment_N_m - 400.0 * GRAVITY_M_PER_S2 * p.geometry.l_cd_m * math.cos(float(kin.alpha3))
    force = p.cylinder.area_1_m2 * r.pressure_1_Pa[-1] - p.cylinder.area_2_m2 * r.pressure_2_Pa[-1]
    assert force == pytest.approx(torque / lever, rel=1e-4)


def test_extend_retract_asymmetry():
    """Symmetric valve, no load, no friction, no lines: v_ext / v_ret = sqrt(A1 / A2)
    (flow balance of eq 23 with p1 = ps - R (A1 v)^2, p2 = R (A2 v)^2 and its mirror)."""
    p = (PARAMS.replace("valve", open_resistance_2_Pa_s2_per_m6=7.27e11, open_resistance_3_Pa_s2_per_m6=7.27e11,
                        leakage_resistance_Pa_s_per_m3=1e20)
         # A vanishing link inertia removes the 1/2 M'(S) v^2 term of the varying lever.
         .replace("link", gravity_moment_N_m=0.0, joint_friction_N_m_s=0.0, inertia_kg_m2=1e-9)
         .replace("cylinder", viscous_friction_N_s_per_m=0.0, coulomb_friction_N=0.0,
                  leakage_resistance_Pa_s_per_m3=1e20)
         .replace("pipes", resistance_1_Pa_s_per_m3=0.0, resistance_2_Pa_s_per_m3=0.0))
    ext = steady_state(p, 2.0, 5.0).stroke_rate_m_per_s
    ret = steady_state(p, 2.0, -5.0).stroke_rate_m_per_s
    c = p.cylinder
    assert ext > 0 > ret
    assert ext / -ret == pytest.approx(math.sqrt(c.area_1_m2 / c.area_2_m2), rel=1e-4)
    r = p.valve.open_resistance_1_Pa_s2_per_m6 / (4.7 / 9.7) ** 2
    v_ext = math.sqrt(c.area_1_m2 * p.supply.supply_pressure_Pa / (r * (c.area_1_m2 ** 3 + c.area_2_m2 ** 3)))
    assert ext == pytest.approx(v_ext, rel=1e-4)


def test_monotone_in_opening():
    commands = [0.5, 1.0, 2.0, 4.0, 8.0, 10.0]
    speeds = [steady_state(PARAMS, 2.0, u).stroke_rate_m_per_s for u in commands]
    assert np.all(np.diff(speeds) > 0)
    travel = [simulate(PARAMS, np.full(300, u), initial_stroke_m=1.5).stroke_m[-1] for u in commands]
    assert np.all(np.diff(travel) > 0)
    speeds_down = [steady_state(PARAMS, 2.0, -u).stroke_rate_m_per_s for u in commands]
    assert np.all(np.diff(speeds_down) < 0)


def test_dead_zone_holds_and_saturation_clips():
    op_in = steady_state(PARAMS, 2.0, 0.25)          # inside the 0.3 V zone
    op_zero = steady_state(PARAMS, 2.0, 0.0)
    assert op_in.stroke_rate_m_per_s == pytest.approx(op_zero.stroke_rate_m_per_s, abs=1e-15)
    assert steady_state(PARAMS, 2.0, 15.0).stroke_rate_m_per_s == steady_state(PARAMS, 2.0, 10.0).stroke_rate_m_per_s


def test_hard_stop_and_physical_pressures():
    """Full command into the end stop: the stroke stays within the penetration F/k; a
    reversing full-amplitude PRBS-like command keeps every absolute pressure >= 0."""
    r = simulate(PARAMS, np.full(1500, 10.0), initial_stroke_m=2.3)
    c, g = PARAMS.cylinder, PARAMS.geometry
    max_force = c.area_1_m2 * PARAMS.supply.supply_pressure_Pa
    k = c.stop_stiffness_N_per_m
    # Static: the stop carries at most the full piston force.
    assert r.stroke_m[-1] <= g.stroke_max_m + 1.01 * max_force / k
    assert abs(r.stroke_rate_m_per_s[-1]) < 1e-6
    # Dynamic: impact energy 1/2 M v^2 plus the force's work, taken by the spring alone.
    mass = c.piston_mass_kg + PARAMS.link.inertia_kg_m2 * float(stroke_ratios(g, g.stroke_max_m).k3) ** 2
    v_hit = r.stroke_rate_m_per_s.max()
    assert 0 < r.stroke_m.max() - g.stroke_max_m <= v_hit * math.sqrt(mass / k) + 2 * max_force / k
    rng = np.random.default_rng(3)
    u = np.repeat(rng.choice([-10.0, 10.0], 40), 50)
    r = simulate(PARAMS, u, initial_stroke_m=2.0)
    p_abs = r.states[:, 2:4] + PARAMS.supply.atmospheric_pressure_Pa
    assert p_abs.min() >= 0.0
    assert g.stroke_min_m - 0.01 < r.stroke_m.min() and r.stroke_m.max() < g.stroke_max_m + 0.01
    # The retracting run empties chamber 2 hard enough to reach the gas-release region.
    assert p_abs.min() < PARAMS.chambers.gas_release_pressure_Pa * 4


@pytest.mark.parametrize("method", ["bs23", "dp45"])
def test_integration_converges(method):
    t = np.arange(3000) / 1000.0
    u = 1.5 * np.sin(2 * np.pi * 0.7 * t) + 0.8 * np.sin(2 * np.pi * 3.1 * t)
    ref = simulate(PARAMS, u, initial_stroke_m=1.6, rtol=1e-11, method="dp45").states[:, :4]
    scale = np.ptp(ref, axis=0)
    errors = []
    for rtol in (1e-4, 1e-6, 1e-8):
        s = simulate(PARAMS, u, initial_stroke_m=1.6, rtol=rtol, method=method).states[:, :4]
        errors.append(np.max(np.abs(s - ref) / scale))
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e-5


def test_coulomb_without_chatter():
    """A slow reversing command: velocity crosses zero without sample-to-sample sign
    alternation, and the integrator does not collapse its step."""
    t = np.arange(4000) / 1000.0
    r = simulate(PARAMS, 0.6 * np.sin(2 * np.pi * 0.5 * t), initial_stroke_m=2.0)
    sign = np.sign(r.stroke_rate_m_per_s)
    changes = np.count_nonzero(np.diff(sign) != 0)
    assert changes <= 8          # about two reversals a period, four periods
    assert r.settings["rejected_steps"] < 0.05 * r.settings["steps"]


def test_stroke_dependent_capacity():
    p = PARAMS.replace("chambers", capacity_model="stroke")
    g, ch, c = p.geometry, p.chambers, p.cylinder
    # At mid-stroke the derived dead volumes give the paper's capacities.
    assert (ch.dead_volume_1_m3 + c.area_1_m2 * g.delta_stroke_m / 2) / ch.bulk_modulus_Pa == pytest.approx(
        ch.capacity_1_m3_per_Pa, rel=1e-3)
    from tlw.plant.hydraulics import chamber_capacities
    from tlw.plant.layout import pack
    from tlw.plant.linearise import linearise
    for s in np.linspace(g.stroke_min_m, g.stroke_max_m, 5):
        c1, c2 = chamber_capacities(s, pack(p))
        assert c1 == pytest.approx((ch.dead_volume_1_m3 + c.area_1_m2 * (s - g.stroke_min_m)) / ch.bulk_modulus_Pa)
        assert c2 == pytest.approx((ch.dead_volume_2_m3 + c.area_2_m2 * (g.stroke_max_m - s)) / ch.bulk_modulus_Pa)
    # The hydraulic natural frequency scales with sqrt(A1^2/C1 + A2^2/C2) (same mass).
    s = g.stroke_min_m + 0.05
    c1, c2 = chamber_capacities(s, pack(p))
    stiff_ratio = (c.area_1_m2 ** 2 / c1 + c.area_2_m2 ** 2 / c2) / (
        c.area_1_m2 ** 2 / ch.capacity_1_m3_per_Pa + c.area_2_m2 ** 2 / ch.capacity_2_m3_per_Pa)

    def oscillatory(params):
        eig = np.linalg.eigvals(linearise(params, s, 1.0).ss.A)
        return np.abs(eig[np.abs(eig.imag) > 1.0][0])
    assert stiff_ratio > 1.1
    assert oscillatory(p) / oscillatory(PARAMS) == pytest.approx(math.sqrt(stiff_ratio), rel=0.05)


def test_spool_dynamics():
    dt = 1e-3
    p1 = PARAMS.replace("valve", spool_model="first")
    r = simulate(p1, np.r_[np.zeros(10), np.full(60, 5.0)], initial_stroke_m=2.0, rtol=1e-9)
    target = (5.0 - 0.3) / 9.7
    t = (np.arange(60)) * dt
    tau = p1.valve.spool_time_constant_s
    np.testing.assert_allclose(r.states[10:, 4], target * (1 - np.exp(-t / tau)), atol=1e-6)
    p2 = PARAMS.replace("valve", spool_model="second")
    r = simulate(p2, np.r_[np.zeros(10), np.full(100, 5.0)], initial_stroke_m=2.0, rtol=1e-9)
    zeta = p2.valve.spool_damping_ratio
    overshoot = r.states[:, 4].max() / target - 1
    assert overshoot == pytest.approx(math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)), rel=0.02)


def test_batch_equals_single():
    variants = [PARAMS.with_load(payload_kg=m) for m in (0.0, 100.0, 300.0)]
    t = np.arange(800) / 1000.0
    u = 2.0 * np.sin(2 * np.pi * 1.0 * t)
    batch = simulate_batch(variants, u, initial_stroke_m=2.0)
    for i, v in enumerate(variants):
        np.testing.assert_array_equal(batch[i], simulate(v, u, initial_stroke_m=2.0).states)
    assert not np.allclose(batch[0], batch[2])


def test_bad_inputs():
    with pytest.raises(ParameterError, match="stroke_m"):
        steady_state(PARAMS, 5.0, 0.0)
    with pytest.raises(ParameterError, match="command_V"):
        simulate(PARAMS, np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ParameterError, match="method"):
        simulate(PARAMS, np.zeros(5), method="euler")


def test_power_rates_balance_pointwise():
    """At every sample, supply power = dE/dt + losses, with dE/dt from the model's own
    derivatives and M(S), M'(S) from the kinematics module: the model is power-consistent."""
    from tlw.plant.layout import pack
    from tlw.plant.model import along_trajectory
    p = PARAMS.with_load(payload_kg=150.0)
    u = np.repeat([0.6, -0.5, 0.8], 300)
    r = simulate(p, u, initial_stroke_m=1.9)
    dys, _ = along_trajectory(np.array(r.states), np.array(u), pack(p))
    c, link, g = p.cylinder, p.link, p.geometry
    v, a = r.stroke_rate_m_per_s, dys[:, 1]
    rat = stroke_ratios(g, r.stroke_m)
    kin = solve_kinematics(g, r.stroke_m, v)
    inertia = link.inertia_kg_m2 + 150.0 * g.l_cd_m ** 2
    mass = c.piston_mass_kg + inertia * rat.k3 ** 2
    d_kin = mass * v * a + inertia * rat.k3 * rat.dk3_dS * v ** 3
    d_pot = (link.gravity_moment_N_m - 150.0 * GRAVITY_M_PER_S2 * g.l_cd_m * np.cos(kin.alpha3)) * kin.omega3
    d_comp = (p.chambers.capacity_1_m3_per_Pa * r.pressure_1_Pa * dys[:, 2]
              + p.chambers.capacity_2_m3_per_Pa * r.pressure_2_Pa * dys[:, 3])
    edges, pipes = _valve_losses(p, r)
    leak = (r.pressure_1_Pa - r.pressure_2_Pa) ** 2 / c.leakage_resistance_Pa_s_per_m3
    friction = (c.viscous_friction_N_s_per_m * v ** 2 + c.coulomb_friction_N * np.tanh(v / c.coulomb_velocity_m_per_s) * v
                + link.joint_friction_N_m_s * (kin.omega3 - kin.omega1) ** 2)
    p_in = p.supply.supply_pressure_Pa * r.output("supply_flow_m3_per_s")
    residual = p_in - (d_kin + d_pot + d_comp + edges + pipes + leak + friction)
    # Round-off of terms up to ~3 kW and the port iteration's 1e-3 Pa: well below 1e-6 W.
    assert np.abs(residual).max() < 1e-6 * np.abs(p_in).max()
