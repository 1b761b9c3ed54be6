"""The parameter set: the paper's values, loading, and the rejection of impossible sets."""

import math

import pytest

from tlw.plant.errors import ParameterError
from tlw.plant.params import load_params, params_from_dict, params_to_dict

PAPER = load_params()


def test_paper_values():
    """Section 2 and 3 of the paper, as printed."""
    p = PAPER
    assert (p.geometry.l_ac_m, p.geometry.l_bc_m, p.geometry.l_cd_m) == (4.0, 3.0, 5.0)
    assert math.degrees(p.geometry.tau_rad) == pytest.approx(70.0, abs=1e-12)
    assert p.geometry.delta_stroke_m == pytest.approx(1.2)
    c = p.cylinder
    assert (c.area_1_m2, c.area_2_m2, c.piston_mass_kg) == (1.14e-3, 0.63e-3, 150.0)
    assert (c.viscous_friction_N_s_per_m, c.coulomb_friction_N, c.leakage_resistance_Pa_s_per_m3) == (1000.0, 920.0, 1.2e14)
    assert p.chambers.capacity_1_m3_per_Pa == p.chambers.capacity_2_m3_per_Pa == 2.9e-12
    assert (p.link.inertia_kg_m2, p.link.joint_friction_N_m_s, p.link.gravity_moment_N_m) == (6000.0, 100.0, 1500.0)
    assert p.valve.open_resistances == (7.27e11, 2.5e12, 2.5e12, 7.27e11)
    assert p.supply.supply_pressure_Pa == 10e6
    assert p.stand.position_quantum_m == 0.5e-6


def test_derived_defaults_are_consistent():
    """Chosen values that are derived from others stay consistent with them."""
    p = PAPER
    ch, c, g = p.chambers, p.cylinder, p.geometry
    for vol, area, cap in ((ch.dead_volume_1_m3, c.area_1_m2, ch.capacity_1_m3_per_Pa),
                           (ch.dead_volume_2_m3, c.area_2_m2, ch.capacity_2_m3_per_Pa)):
        assert (vol + area * g.delta_stroke_m / 2) / ch.bulk_modulus_Pa == pytest.approx(cap, rel=1e-3)
    # Hagen-Poiseuille 128 eta L / (pi d^4), eta = 0.028 Pa s, L = 2 m, d = 10 mm.
    assert p.pipes.resistance_1_Pa_s_per_m3 == pytest.approx(128 * 0.028 * 2 / (math.pi * 0.01 ** 4), rel=0.02)
    assert p.stand.command_quantum_V == 20.0 / 4096
    # The stroke lies on one side of phi = 90 deg (S = sqrt(l_AC^2 - l_BC^2)).
    assert g.stroke_max_m < math.sqrt(g.l_ac_m ** 2 - g.l_bc_m ** 2)


def test_round_trip_and_immutability():
    again = params_from_dict(params_to_dict(PAPER))
    assert params_to_dict(again) == params_to_dict(PAPER)
    with pytest.raises(AttributeError):
        PAPER.cylinder.area_1_m2 = 1.0  # frozen


def _with(section, **values):
    data = params_to_dict(PAPER)
    data[section].update(values)
    return data


@pytest.mark.parametrize("section, values, message", [
    ("cylinder", {"area_1_m2": 0.0}, r"\[cylinder\] area_1_m2: must be positive, got 0.0"),
    ("cylinder", {"piston_mass_kg": -1.0}, "piston_mass_kg: must be positive"),
    ("chambers", {"capacity_1_m3_per_Pa": 0.0}, "capacity_1_m3_per_Pa: must be positive"),
    ("valve", {"open_resistance_2_Pa_s2_per_m6": -5.0}, "open_resistance_2_Pa_s2_per_m6: must be positive"),
    ("valve", {"dead_zone_V": 10.0}, "dead_zone_V: must be narrower than the command range"),
    ("valve", {"spool_model": "third"}, "spool_model: expected one of"),
    ("geometry", {"stroke_max_m": 7.5}, "triangle ABC closes only for"),
    ("geometry", {"stroke_min_m": 0.9}, "triangle ABC closes only for"),
    ("geometry", {"stroke_max_m": 1.0}, "stroke_max_m: must exceed stroke_min_m"),
    ("cylinder", {"area_2_m2": 2e-3}, "rod-side area must not exceed"),
    ("supply", {"supply_pressure_Pa": -1.0}, "supply_pressure_Pa: must be positive"),
    ("link", {"inertia_kg_m2": float("nan")}, "expected a finite number"),
    ("load", {"payload_kg": "heavy"}, "payload_kg: expected a number, got 'heavy'"),
])
def test_impossible_sets_rejected(section, values, message):
    with pytest.raises(ParameterError, match=message):
        params_from_dict(_with(section, **values))


def test_unknown_and_missing_keys():
    data = _with("valve", spool_gain=1.0)
    with pytest.raises(ParameterError, match=r"\[valve\] unknown key\(s\) \['spool_gain'\]"):
        params_from_dict(data)
    data = params_to_dict(PAPER)
    del data["pipes"]["resistance_2_Pa_s_per_m3"]
    with pytest.raises(ParameterError, match=r"\[pipes\] missing key\(s\) \['resistance_2_Pa_s_per_m3'\]"):
        params_from_dict(data)
    with pytest.raises(ParameterError, match="missing section"):
        params_from_dict({k: v for k, v in params_to_dict(PAPER).items() if k != "fluid"})


def test_files(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\nl_ac_m = 4")
    with pytest.raises(ParameterError, match="invalid TOML"):
        load_params(bad)


def test_replace_validates():
    with pytest.raises(ParameterError, match="must be non-negative"):
        PAPER.with_load(payload_kg=-3.0)
    with pytest.raises(ParameterError, match="unknown key"):
        PAPER.replace("load", mass=3.0)
    assert PAPER.with_load(external_force_N=500.0).load.external_force_N == 500.0
