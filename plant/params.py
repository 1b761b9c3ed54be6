"""The plant's parameter set: typed, validated, immutable, loaded from TOML with units.

The default set is the paper's manipulator (``paper.toml`` beside this module); every
key carries its SI unit as a suffix and every value not printed in the paper says where it
comes from. Loading checks that each section has exactly the expected keys and that the set is
physically possible; an impossible set raises :class:`ParameterError` naming the key.

>>> p = load_params()
>>> p.cylinder.area_1_m2
0.00114
>>> heavier = p.with_load(payload_kg=200.0)
>>> heavier.load.payload_kg, p.load.payload_kg
(200.0, 0.0)
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from .errors import ParameterError

__all__ = [
    "Geometry", "Cylinder", "Chambers", "Link", "Load", "Valve", "Pipes", "Supply", "Fluid",
    "Stand", "PlantParams", "load_params", "params_from_dict", "params_to_dict",
    "DEFAULT_PARAMS_FILE",
]

DEFAULT_PARAMS_FILE = "paper.toml"

_POSITIVE = "positive"
_NONNEG = "non-negative"


def _q(check: str | None = _POSITIVE, choices: tuple[str, ...] | None = None):
    """A dataclass field with its validation rule in the metadata."""
    return field(metadata={"check": check, "choices": choices})


class _Section:
    """Base of the parameter sections: per-field checks, then the section's own relations."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            where = f"[{self._section}] {f.name}"
            choices = f.metadata.get("choices")
            if choices is not None:
                if value not in choices:
                    raise ParameterError(f"{where}: expected one of {list(choices)}, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{where}: expected a number, got {value!r}")
            value = float(value)
            object.__setattr__(self, f.name, value)
            if not math.isfinite(value):
                raise ParameterError(f"{where}: expected a finite number, got {value!r}")
            check = f.metadata.get("check")
            if check == _POSITIVE and not value > 0:
                raise ParameterError(f"{where}: must be positive, got {value!r}")
            if check == _NONNEG and not value >= 0:
                raise ParameterError(f"{where}: must be non-negative, got {value!r}")
        self._check()

    _section = ""

    def _check(self) -> None:
        """Relations between the fields of one section; raise ParameterError."""


@dataclass(frozen=True)
class Geometry(_Section):
    """Link lengths and stroke range of Fig. 2 [m, rad].

    Attributes
    ----------
    l_ac_m, l_bc_m, l_cd_m : float
        Lengths l_AC (fixed link from the cylinder's base joint A to the pivot C), l_BC (from
        the rod joint B to C) and l_CD (from C to the end point D) [m].
    tau_rad : float
        Angle tau of the fixed link AC (eqs 2-3) [rad].
    stroke_min_m, stroke_max_m : float
        Shortest and longest pin-to-pin length S_AB of the cylinder [m].
    """

    l_ac_m: float = _q()
    l_bc_m: float = _q()
    l_cd_m: float = _q()
    tau_rad: float = _q(None)
    stroke_min_m: float = _q()
    stroke_max_m: float = _q()
    _section = "geometry"

    def _check(self) -> None:
        if not self.stroke_max_m > self.stroke_min_m:
            raise ParameterError(
                f"[geometry] stroke_max_m: must exceed stroke_min_m = {self.stroke_min_m} m, "
                f"got {self.stroke_max_m} m")
        lo, hi = abs(self.l_ac_m - self.l_bc_m), self.l_ac_m + self.l_bc_m
        if not (lo < self.stroke_min_m and self.stroke_max_m < hi):
            raise ParameterError(
                f"[geometry] stroke range [{self.stroke_min_m}, {self.stroke_max_m}] m: triangle ABC "
                f"closes only for |l_AC - l_BC| = {lo} m < S_AB < l_AC + l_BC = {hi} m")

    @property
    def mid_stroke_m(self) -> float:
        """The middle of the stroke range [m]: the default operating point of every layer."""
        return 0.5 * (self.stroke_min_m + self.stroke_max_m)

    @property
    def delta_stroke_m(self) -> float:
        """Usable stroke Delta S, eq 1 [m]."""
        return self.stroke_max_m - self.stroke_min_m


@dataclass(frozen=True)
class Cylinder(_Section):
    """Differential cylinder AB: areas, inflated mass, friction, leakage, end stops (eq 27-29).

    Attributes
    ----------
    area_1_m2, area_2_m2 : float
        Piston-side area A_1 and rod-side area A_2 [m^2] (A_2 <= A_1).
    piston_mass_kg : float
        Inflated mass I_s on the piston [kg].
    viscous_friction_N_s_per_m : float
        Viscous friction coefficient R_s [N s/m].
    coulomb_friction_N : float
        Coulomb friction force SE_q [N], regularised as SE_q tanh(v / v_c).
    coulomb_velocity_m_per_s : float
        Regularisation velocity v_c of the Coulomb friction [m/s].
    leakage_resistance_Pa_s_per_m3 : float
        Internal (piston seal) leakage resistance R_l [Pa s/m^3].
    stop_stiffness_N_per_m, stop_damping_N_s_per_m : float
        Stiffness [N/m] and damping [N s/m] of the penalty contact at the stroke ends.
    """

    area_1_m2: float = _q()
    area_2_m2: float = _q()
    piston_mass_kg: float = _q()
    viscous_friction_N_s_per_m: float = _q(_NONNEG)
    coulomb_friction_N: float = _q(_NONNEG)
    coulomb_velocity_m_per_s: float = _q()
    leakage_resistance_Pa_s_per_m3: float = _q()
    stop_stiffness_N_per_m: float = _q()
    stop_damping_N_s_per_m: float = _q(_NONNEG)
    _section = "cylinder"

    def _check(self) -> None:
        if not self.area_2_m2 <= self.area_1_m2:
            raise ParameterError(
                f"[cylinder] area_2_m2: the rod-side area must not exceed the piston area "
                f"{self.area_1_m2} m^2, got {self.area_2_m2} m^2")


@dataclass(frozen=True)
class Chambers(_Section):
    """Hydraulic capacities of the two chambers (eqs 27-28) and the cavitation scale.

    Attributes
    ----------
    capacity_model : {"constant", "stroke"}
        Constant capacities C_1, C_2 as in the paper, or C_i = (V_dead,i + A_i x_i) / beta.
    capacity_1_m3_per_Pa, capacity_2_m3_per_Pa : float
        Hydraulic capacities C_1, C_2 of the chambers of the "constant" model [m^3/Pa].
    bulk_modulus_Pa : float
        Effective bulk modulus beta of the oil with hoses [Pa].
    dead_volume_1_m3, dead_volume_2_m3 : float
        Dead volumes V_dead,1, V_dead,2 of the "stroke" model [m^3].
    gas_release_pressure_Pa : float
        Absolute pressure below which the effective bulk modulus falls (cavitation) [Pa].
    """

    capacity_model: str = _q(None, ("constant", "stroke"))
    capacity_1_m3_per_Pa: float = _q()
    capacity_2_m3_per_Pa: float = _q()
    bulk_modulus_Pa: float = _q()
    dead_volume_1_m3: float = _q()
    dead_volume_2_m3: float = _q()
    gas_release_pressure_Pa: float = _q()
    _section = "chambers"


@dataclass(frozen=True)
class Link(_Section):
    """Link CD: inflated inertia about C, joint friction, gravity moment (eq 30).

    Attributes
    ----------
    inertia_kg_m2 : float
        Inflated moment of inertia I_0 of link CD about C [kg m^2].
    joint_friction_N_m_s : float
        Viscous joint friction R_b [N m s].
    gravity_moment_N_m : float
        Gravity and external load moment SE_g, resisting lifting [N m].
    """

    inertia_kg_m2: float = _q()
    joint_friction_N_m_s: float = _q(_NONNEG)
    gravity_moment_N_m: float = _q(None)
    _section = "link"


@dataclass(frozen=True)
class Load(_Section):
    """Payload at the end point D and an external force on the rod (the robustness knobs).

    Attributes
    ----------
    payload_kg : float
        Payload at the end point D [kg].
    external_force_N : float
        External force on the piston rod, positive against extension [N].
    """

    payload_kg: float = _q(_NONNEG)
    external_force_N: float = _q(None)
    _section = "load"


@dataclass(frozen=True)
class Valve(_Section):
    """Proportional valve as a bridge of four orifices (eqs 23-24). Edges: 1 P->A, 2 A->T,
    3 P->B, 4 B->T; a positive command opens 1 and 4 (extension, lifting).

    Attributes
    ----------
    command_max_V : float
        Command range +-command_max_V [V].
    dead_zone_V : float
        Half-width of the amplifier's zone of insensitivity [V].
    open_resistance_1_Pa_s2_per_m6, open_resistance_2_Pa_s2_per_m6 : float
        Full-opening resistances R_1 (P->A) and R_2 (A->T) of eq 24 [Pa s^2/m^6].
    open_resistance_3_Pa_s2_per_m6, open_resistance_4_Pa_s2_per_m6 : float
        Full-opening resistances R_3 (P->B) and R_4 (B->T) of eq 24 [Pa s^2/m^6].
    leakage_resistance_Pa_s_per_m3 : float
        Laminar leakage resistance of a closed edge [Pa s/m^3].
    transition_pressure_Pa : float
        Pressure drop dp_t of the laminar-turbulent transition of the orifice law [Pa].
    discharge_coefficient : float
        Discharge coefficient mu of the orifices, in (0, 1].
    spool_model : {"none", "first", "second"}
        Spool dynamics: none (opening proportional to the command), first or second order.
    spool_time_constant_s : float
        Time constant of the first-order spool [s].
    spool_natural_frequency_rad_per_s, spool_damping_ratio : float
        Natural frequency [rad/s] and damping ratio of the second-order spool.
    """

    command_max_V: float = _q()
    dead_zone_V: float = _q(_NONNEG)
    open_resistance_1_Pa_s2_per_m6: float = _q()
    open_resistance_2_Pa_s2_per_m6: float = _q()
    open_resistance_3_Pa_s2_per_m6: float = _q()
    open_resistance_4_Pa_s2_per_m6: float = _q()
    leakage_resistance_Pa_s_per_m3: float = _q()
    transition_pressure_Pa: float = _q()
    discharge_coefficient: float = _q()
    spool_model: str = _q(None, ("none", "first", "second"))
    spool_time_constant_s: float = _q()
    spool_natural_frequency_rad_per_s: float = _q()
    spool_damping_ratio: float = _q()
    _section = "valve"

    def _check(self) -> None:
        if not self.dead_zone_V < self.command_max_V:
            raise ParameterError(
                f"[valve] dead_zone_V: must be narrower than the command range "
                f"+-{self.command_max_V} V, got {self.dead_zone_V} V")
        if not self.discharge_coefficient <= 1.0:
            raise ParameterError(
                f"[valve] discharge_coefficient: must be in (0, 1], got {self.discharge_coefficient}")

    @property
    def open_resistances(self) -> tuple[float, float, float, float]:
        """Full-opening resistances R_1..R_4 [Pa s^2/m^6]."""
        return (self.open_resistance_1_Pa_s2_per_m6, self.open_resistance_2_Pa_s2_per_m6,
                self.open_resistance_3_Pa_s2_per_m6, self.open_resistance_4_Pa_s2_per_m6)


@dataclass(frozen=True)
class Pipes(_Section):
    """Laminar line resistances between valve and cylinder (eqs 25-26).

    Attributes
    ----------
    resistance_1_Pa_s_per_m3, resistance_2_Pa_s_per_m3 : float
        Line resistances R_p1 (valve to chamber 1) and R_p2 (valve to chamber 2) [Pa s/m^3].
    """

    resistance_1_Pa_s_per_m3: float = _q(_NONNEG)
    resistance_2_Pa_s_per_m3: float = _q(_NONNEG)
    _section = "pipes"


@dataclass(frozen=True)
class Supply(_Section):
    """Supply and tank pressures (gauge) and the atmosphere that makes them absolute.

    Attributes
    ----------
    supply_pressure_Pa, tank_pressure_Pa : float
        Supply pressure p and tank pressure, gauge [Pa].
    atmospheric_pressure_Pa : float
        Atmospheric pressure, added to gauge pressures to make them absolute [Pa].
    """

    supply_pressure_Pa: float = _q()
    tank_pressure_Pa: float = _q(None)
    atmospheric_pressure_Pa: float = _q()
    _section = "supply"

    def _check(self) -> None:
        if not self.tank_pressure_Pa + self.atmospheric_pressure_Pa >= 0:
            raise ParameterError(
                f"[supply] tank_pressure_Pa: absolute tank pressure must be >= 0, got "
                f"{self.tank_pressure_Pa + self.atmospheric_pressure_Pa} Pa")
        if not self.supply_pressure_Pa > self.tank_pressure_Pa:
            raise ParameterError(
                f"[supply] supply_pressure_Pa: must exceed the tank pressure "
                f"{self.tank_pressure_Pa} Pa, got {self.supply_pressure_Pa} Pa")


@dataclass(frozen=True)
class Fluid(_Section):
    """Hydraulic oil.

    Attributes
    ----------
    density_kg_per_m3 : float
        Density of the oil [kg/m^3].
    """

    density_kg_per_m3: float = _q()
    _section = "fluid"


@dataclass(frozen=True)
class Stand(_Section):
    """The test stand's measurement chain (Sec. 4, Fig. 7).

    Attributes
    ----------
    sample_rate_Hz : float
        Sample rate of the recorder [Hz].
    position_quantum_m, position_noise_m : float
        Resolution and noise (1 sigma) of the position converter [m].
    pressure_quantum_Pa, pressure_noise_Pa : float
        Recorded resolution and noise (1 sigma) of the pressure transducers [Pa].
    force_quantum_N, force_noise_N : float
        Recorded resolution and noise (1 sigma) of the load cell [N].
    command_quantum_V : float
        Resolution of the command DAC [V].
    """

    sample_rate_Hz: float = _q()
    position_quantum_m: float = _q()
    position_noise_m: float = _q(_NONNEG)
    pressure_noise_Pa: float = _q(_NONNEG)
    force_noise_N: float = _q(_NONNEG)
    pressure_quantum_Pa: float = _q()
    force_quantum_N: float = _q()
    command_quantum_V: float = _q()
    _section = "stand"


_SECTIONS = {
    "geometry": Geometry, "cylinder": Cylinder, "chambers": Chambers, "link": Link,
    "load": Load, "valve": Valve, "pipes": Pipes, "supply": Supply, "fluid": Fluid,
    "stand": Stand,
}


@dataclass(frozen=True)
class PlantParams:
    """The whole parameter set; build with :func:`load_params` or :func:`params_from_dict`.

    Attributes
    ----------
    geometry, cylinder, chambers, link, load, valve, pipes, supply, fluid, stand : section
        The sections, of the classes of the same names (:class:`Geometry`, ...).
    source : str
        Where the set came from (file name), for messages and metadata.
    """

    geometry: Geometry
    cylinder: Cylinder
    chambers: Chambers
    link: Link
    load: Load
    valve: Valve
    pipes: Pipes
    supply: Supply
    fluid: Fluid
    stand: Stand
    source: str = "paper.toml"

    def __post_init__(self) -> None:
        valve = self.valve
        if self.stand.command_quantum_V >= valve.command_max_V:
            raise ParameterError(
                f"[stand] command_quantum_V: must be finer than the command range "
                f"+-{valve.command_max_V} V, got {self.stand.command_quantum_V} V")

    def replace(self, section: str, **values: float | str) -> "PlantParams":
        """A copy with some fields of one section changed (validated again).

        >>> load_params().replace("supply", supply_pressure_Pa=16e6).supply.supply_pressure_Pa
        16000000.0
        """
        if section not in _SECTIONS:
            raise ParameterError(f"unknown parameter section {section!r}; expected one of {list(_SECTIONS)}")
        current = getattr(self, section)
        names = {f.name for f in dataclasses.fields(current)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ParameterError(f"[{section}] unknown key(s) {unknown}; expected some of {sorted(names)}")
        return dataclasses.replace(self, **{section: dataclasses.replace(current, **values)})

    def with_load(self, *, payload_kg: float | None = None,
                  external_force_N: float | None = None) -> "PlantParams":
        """A copy with another payload at D ``payload_kg`` [kg] and/or external rod force
        ``external_force_N`` [N]; ``None`` keeps the current value."""
        values = {k: v for k, v in (("payload_kg", payload_kg), ("external_force_N", external_force_N))
                  if v is not None}
        return self.replace("load", **values)


def params_from_dict(data: dict, source: str = "<dict>") -> PlantParams:
    """Build a validated :class:`PlantParams` from a nested mapping ``data`` (the TOML's
    layout); ``source`` names it in messages and becomes :attr:`PlantParams.source`."""
    if not isinstance(data, dict):
        raise ParameterError(f"{source}: expected a table of sections, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ParameterError(f"{source}: unknown section(s) {unknown}; expected {list(_SECTIONS)}")
    sections = {}
    for name, cls in _SECTIONS.items():
        table = data.get(name)
        if not isinstance(table, dict):
            raise ParameterError(f"{source}: missing section [{name}]")
        names = [f.name for f in dataclasses.fields(cls)]
        extra = sorted(set(table) - set(names))
        if extra:
            raise ParameterError(f"{source}: [{name}] unknown key(s) {extra}")
        missing = [n for n in names if n not in table]
        if missing:
            raise ParameterError(f"{source}: [{name}] missing key(s) {missing}")
        try:
            sections[name] = cls(**table)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None
    try:
        return PlantParams(**sections, source=source)
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None


def params_to_dict(params: PlantParams) -> dict:
    """The nested mapping :func:`params_from_dict` reads, of ``params`` (for JSON metadata and
    model files)."""
    return {name: dataclasses.asdict(getattr(params, name)) for name in _SECTIONS}


def load_params(path: str | Path | None = None) -> PlantParams:
    """Load the parameter file ``path`` (TOML); ``None`` gives the paper's default set.

    Raises :class:`ParameterError` for a missing, unreadable or invalid file.
    """
    if path is None:
        text = resources.files(__package__).joinpath(DEFAULT_PARAMS_FILE).read_text("utf-8")
        source = DEFAULT_PARAMS_FILE
    else:
        source = str(path)
        try:
            text = Path(path).read_text("utf-8")
        except FileNotFoundError:
            raise ParameterError(f"parameter file {source}: not found") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ParameterError(f"parameter file {source}: cannot read ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"parameter file {source}: invalid TOML ({exc})") from None
    return params_from_dict(data, source=source)
