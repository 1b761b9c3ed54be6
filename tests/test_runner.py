"""The closed-loop runner (tlw.design.runner).

References: the linear loop is checked against python-control's ``feedback`` and
``forced_response`` of the same discrete loop (an independent implementation of the same
recursion); the measurement against :class:`tlw.plant.measurement.MeasurementChain` (the
stand's chain applied to the whole true record); the inflated mass against the compiled
plant's own mass term (:func:`tlw.plant.mechanics.generalised_forces`,
M = m_piston + (I_link + m_D l_CD^2) k3^2, eq 30 of the paper folded on the stroke).
"""

import io

import control
import numpy as np
import pytest

from tlw.design.base import Controller, DeadZoneCompensation, DesignError
from tlw.design.plant_model import design_model_from_plant
from tlw.design.runner import ClosedLoopResult, Scenario, plot_closed_loop, run_closed_loop
from tlw.design.sweeps import (inflated_mass_kg, load_mass_variants, sweep_external_force,
                               sweep_load_mass)
from tlw.plant.layout import pack
from tlw.plant.measurement import MeasurementChain
from tlw.plant.mechanics import generalised_forces
from tlw.plant.params import load_params


class Proportional(Controller):
    """u = kp (r - measured stroke), optionally through the inverse dead zone."""

    name = "P"

    def __init__(self, kp, sample_time_s=1e-3, dead_zone_V=0.0):
        super().__init__(sample_time_s)
        self.kp = kp
        self.compensate = DeadZoneCompensation(dead_zone_V)
        self.calls = 0

    def _step(self, reference_m, measurement):
        self.calls += 1
        return self.compensate(self.kp * (reference_m - measurement[0]))

    def _reset(self):
        self.calls = 0


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def model(params):
    return design_model_from_plant(params)


def test_linear_plant_matches_python_control_feedback(params, model):
    kp = 3.0    # V/m: GM 2.3 on the lightly damped axis, 0.15 V at the step: no saturation
    scenario = Scenario(duration_s=3.0, step_m=0.05, step_time_s=0.2, noise=False, quantise=False)
    res = run_closed_loop(Proportional(kp), params, scenario, plant="linear", design_model=model)
    loop = control.feedback(kp * model.sys_d, 1)
    ref = control.forced_response(loop, T=res.time_s, U=res.reference_m - model.operating_stroke_m)
    # The same linear recursion in two realisations: equal to rounding (observed 4e-15 m).
    np.testing.assert_allclose(res.stroke_m, ref.outputs + model.operating_stroke_m, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.command_V, kp * (res.reference_m - res.stroke_m), atol=1e-12)
    assert not res.saturated.any()
    assert res.states.shape == (3000, model.sys_d.nstates)


def test_linear_plant_rest_state_off_the_operating_point(params, model):
    # The run starts at the stroke asked for, in the state nearest to rest: the linearised
    # axis is an integrator up to the gravity stiffness and the leakage (pole at +4e-5 1/s),
    # so with u = 0 it stays there to well under a millimetre over 0.5 s.
    res = run_closed_loop(Proportional(0.0), params,
                          Scenario(duration_s=0.5, step_m=0.0, initial_stroke_m=1.8, noise=False,
                                   quantise=False), plant="linear", design_model=model)
    assert res.stroke_m[0] == pytest.approx(1.8, abs=1e-12)
    np.testing.assert_allclose(res.stroke_m, 1.8, atol=1e-4)


def test_nonlinear_p_control_reaches_the_set_position(params):
    ctrl = Proportional(5.0, dead_zone_V=params.valve.dead_zone_V)
    scenario = Scenario(duration_s=4.0, step_m=0.1, step_time_s=0.1, seed=3)
    res = run_closed_loop(ctrl, params, scenario)
    assert ctrl.calls == 4000
    # The inverse dead zone leaves a band 0.01 V / kp = 2 mm where the valve stays shut (and
    # the holding creep is 0.8 mm/s): the loop ends within a few mm of 2.1 m.
    assert abs(res.stroke_m[-1] - 2.1) < 3e-3
    m = res.step_metrics()
    assert m.abs_offset_m < 3e-3 and m.overshoot_percent < 1.0 and m.settling_time_s < 3.0
    # Deterministic for a seed; another seed gives other noise.
    again = run_closed_loop(ctrl, params, scenario)
    np.testing.assert_array_equal(again.measured, res.measured)
    np.testing.assert_array_equal(again.states, res.states)
    other = run_closed_loop(ctrl, params, Scenario(duration_s=4.0, step_m=0.1, seed=4))
    assert not np.array_equal(other.measured[:, 1], res.measured[:, 1])


def test_measurement_is_the_stands_chain(params):
    res = run_closed_loop(Proportional(5.0, dead_zone_V=0.3), params,
                          Scenario(duration_s=1.0, step_m=0.05, seed=11))
    chain = MeasurementChain.from_stand(params.stand)
    rec = chain.measure({"stroke_m": res.stroke_m, "pressure_1_Pa": res.states[:, 2],
                         "pressure_2_Pa": res.states[:, 3]}, seed=11)
    # Same noise streams and rounding; the chain also rounds to the quantum's decimals, a
    # change below 1e-9 of a quantum.
    np.testing.assert_allclose(res.measured[:, 0], rec["stroke_m"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(res.measured[:, 1], rec["pressure_1_Pa"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(res.measured[:, 2], rec["pressure_2_Pa"], rtol=0, atol=1e-7)
    quiet = run_closed_loop(Proportional(5.0, dead_zone_V=0.3), params,
                            Scenario(duration_s=0.2, step_m=0.05, noise=False))
    steps = quiet.measured[:, 0] / params.stand.position_quantum_m
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)          # on the 0.5 um grid
    assert np.max(np.abs(quiet.measured[:, 0] - quiet.stroke_m)) <= 0.25e-6 + 1e-15


def test_disturbance_force_step_at_its_sample(params):
    ctrl = Proportional(5.0, dead_zone_V=0.3)
    base = Scenario(duration_s=3.0, step_m=0.0, noise=False)
    force = Scenario(duration_s=3.0, step_m=0.0, noise=False, force_step_N=2000.0,
                     force_step_time_s=1.0)
    r0, r1 = run_closed_loop(ctrl, params, base), run_closed_loop(ctrl, params, force)
    k = 1000
    # The force acts from sample k on: states equal up to k, pressures differ from k + 1.
    np.testing.assert_array_equal(r1.states[:k + 1], r0.states[:k + 1])
    assert np.all(np.abs(r1.states[k + 1:k + 50, 2] - r0.states[k + 1:k + 50, 2]) > 1.0)
    # Against extension: the loop is pushed back, then the cylinder carries the extra force
    # except what the Coulomb friction (920 N) holds.
    a1, a2 = params.cylinder.area_1_m2, params.cylinder.area_2_m2
    df = (a1 * r1.states[-1, 2] - a2 * r1.states[-1, 3]) - (a1 * r0.states[-1, 2] - a2 * r0.states[-1, 3])
    assert 2000.0 - 920.0 - 50.0 < df < 2000.0 + 920.0
    assert r1.stroke_m.min() < r0.stroke_m.min() - 5e-4
    assert r1.settings["force_step_N"] == 2000.0


def test_run_records_its_timing(params):
    # Speed is measured in benchmarks/; here only that the figures are recorded.
    res = run_closed_loop(Proportional(5.0, dead_zone_V=0.3), params, Scenario(duration_s=0.2))
    assert 0 <= res.settings["controller_s"] <= res.settings["elapsed_s"]


def test_result_is_read_only_and_exports(params):
    res = run_closed_loop(Proportional(5.0, dead_zone_V=0.3), params, Scenario(duration_s=0.3))
    with pytest.raises(ValueError):
        res.stroke_m[0] = 0.0
    with pytest.raises(TypeError):
        res.settings["plant"] = "linear"
    frame = res.to_pandas()
    assert list(frame.columns[:7]) == ["time_s", "reference_m", "stroke_m", "measured_stroke_m",
                                       "measured_pressure_1_Pa", "measured_pressure_2_Pa",
                                       "command_V"]
    assert "state_pressure_1_Pa" in frame and len(frame) == 300
    assert frame.attrs["plant"] == "nonlinear" and res.settings["controller"]["controller"] == "P"
    fig = plot_closed_loop([res, res], ["a", "b"])
    # One panel per quantity (stroke, command, p1, p2), named with its unit; the shared
    # reference is drawn once.
    assert len(fig.axes) == 4 and len(fig.axes[0].lines) == 3
    assert [ax.get_ylabel().split("[")[-1] for ax in fig.axes] == ["mm]", "V]", "MPa]", "MPa]"]
    with pytest.raises(DesignError, match="at most 5 runs"):
        plot_closed_loop([res] * 6)
    buf = io.BytesIO()
    res.plot("run").savefig(buf, format="png")
    assert buf.getvalue()[:4] == b"\x89PNG"


def test_load_mass_variants_have_the_intended_inflated_mass(params):
    factors = np.linspace(0.5, 2.0, 11)
    variants = load_mass_variants(params, factors)
    m0 = inflated_mass_kg(params)
    stroke = 2.0
    for f, variant in variants:
        # The compiled plant's own mass term at mid-stroke: an independent formula.
        mass = generalised_forces(stroke, 0.0, 0.0, 0.0, pack(variant))[0]
        assert mass == pytest.approx(f * m0, rel=1e-12)
        assert inflated_mass_kg(variant) == pytest.approx(f * m0, rel=1e-12)
        if f < 1:
            assert variant.load.payload_kg == 0.0 and variant.link.inertia_kg_m2 < 6000.0
        else:
            assert variant.link.inertia_kg_m2 == 6000.0 and variant.load.payload_kg >= 0.0
    # The paper's set: M = 150 + 6000 / (3 sin phi)^2 with cos phi = -1/4 at S = 2 m.
    assert m0 == pytest.approx(150.0 + 6000.0 / (9.0 * (1 - 1 / 16)), rel=1e-12)
    with pytest.raises(DesignError, match="piston mass"):
        load_mass_variants(params, [0.1])


def test_sweeps(params):
    ctrl = Proportional(5.0, dead_zone_V=0.3)
    scenario = Scenario(duration_s=1.0, step_m=0.05)
    runs = sweep_load_mass(ctrl, params, scenario, factors=[0.5, 2.0])
    assert [v for v, _ in runs] == [0.5, 2.0] and isinstance(runs[0][1], ClosedLoopResult)
    # A heavier axis rings more slowly: the runs differ.
    assert not np.array_equal(runs[0][1].stroke_m, runs[1][1].stroke_m)
    table = sweep_load_mass(ctrl, params, scenario, factors=[0.5, 2.0], as_frame=True)
    assert table.index.tolist() == [0.5, 1.0, 2.0] and table.index.name == "mass_factor"
    assert table.loc[1.0, "iae_m_s_change_percent"] == 0.0
    payload = sweep_load_mass(lambda p: Proportional(5.0, dead_zone_V=0.3), params, scenario,
                              masses_kg=[100.0])
    assert payload[0][1].settings["controller"]["controller"] == "P"
    forces = sweep_external_force(ctrl, params, scenario, forces_N=[-1000.0, 1000.0], as_frame=True)
    assert forces.index.tolist() == [-1000.0, 0.0, 1000.0]
    assert forces.loc[0.0, "abs_offset_m_change_percent"] == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(duration_s=-1.0), "duration_s: expected a positive duration"),
    (dict(step_time_s=9.0), "step_time_s: expected a time in"),
    (dict(seed=-1), "seed: expected a non-negative integer"),
    (dict(reference_m=np.ones((2, 2))), "reference_m: expected a finite 1-D array"),
    (dict(noise="yes"), "noise: expected True or False"),
])
def test_scenario_errors(kwargs, match):
    with pytest.raises(DesignError, match=match):
        Scenario(**kwargs)


def test_run_errors(params, model):
    ctrl = Proportional(1.0)
    with pytest.raises(DesignError, match="design_model: expected a DesignModel"):
        run_closed_loop(ctrl, params, Scenario(duration_s=0.1), plant="linear")
    with pytest.raises(DesignError, match="no force input"):
        run_closed_loop(ctrl, params, Scenario(duration_s=0.1, force_step_N=10.0), plant="linear",
                        design_model=model)
    with pytest.raises(DesignError, match="plant: expected one of"):
        run_closed_loop(ctrl, params, Scenario(duration_s=0.1), plant="ideal")
    with pytest.raises(DesignError, match="controller's sample time 0.002"):
        run_closed_loop(Proportional(1.0, sample_time_s=2e-3), params, Scenario(duration_s=0.1),
                        plant="linear", design_model=model)
    with pytest.raises(DesignError, match="reference_m: expected 100 samples"):
        run_closed_loop(ctrl, params, Scenario(duration_s=0.1, reference_m=np.full(300, 2.0)))
