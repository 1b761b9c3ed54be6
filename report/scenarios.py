"""What a robustness study runs: its definition and the scenarios drawn from it.

A study varies up to :data:`MAX_VARIED` quantities of the plant inside a box of ranges
(:data:`RANGE_KEYS`), and runs every controller on

- the **nominal** plant (``"nominal"``);
- all ``2**k`` **corners** of the box of the ``k`` varied quantities (``"corner-00"`` ...;
  corner ``j`` takes the upper bound of quantity ``i`` where bit ``i`` of ``j`` is set, the
  quantities in the order of :data:`RANGE_KEYS`), since sampling alone misses the worst cases;
  k is capped at :data:`MAX_VARIED` (64 corners) so that the corners stay a small part of the
  work; a range with ``lo == hi`` is a fixed offset, not a varied quantity;
- a **grid** over the axes of ``grid`` (``linspace(lo, hi, n)`` per axis, full factorial, the
  other quantities nominal; ``"grid-00"`` ...);
- ``n_montecarlo`` **Monte-Carlo** draws, uniform in the box (``"mc-000"`` ...), each also
  drawing the identified parameters of a grey-box model file from their estimated
  distribution when ``model_file`` is given: normal in the scale the fit estimated the
  covariance in (log of the parameters for the grey-box fit), with the standard errors and
  the correlation of the file; a draw the plant parameter set refuses is rejected and drawn
  again, a bounded number of times (:mod:`tlw.report.identified`).

Draw ``i`` uses its own random stream, ``SeedSequence(seed, spawn_key=(1, i))``, so that
``mc-013`` is the same plant whatever ``n_montecarlo`` is; the noise seed of every scenario but
the nominal one (the nominal scenario's own seed) is the CRC-32 of ``"{seed}:{scenario_id}"``.
"""

from __future__ import annotations

import itertools
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from tlw.design.catalogue import CONTROLLER_NAMES
from tlw.design.evaluate import DEFAULT_SCENARIO
from tlw.design.runner import Scenario
from tlw.design.sweeps import load_mass_variants
from tlw.identify.greybox_params import apply_to_params, resolve_free, unit_keyed
from tlw.plant.frozen_mapping import FrozenMapping
from tlw.plant.limits import read_toml
from tlw.plant.params import PlantParams

from .errors import StudyError
from .identified import IdentifiedDistribution

__all__ = ["StudyError", "RANGE_KEYS", "MAX_VARIED", "MAX_SCENARIOS", "DEFAULT_RANGES", "StudyDefinition",
           "ScenarioSpec", "scenarios", "identified_distribution", "plant_for"]

#: The quantities a study may vary [unit in the name]. ``mass_factor`` scales the inflated
#: mass on the stroke (:func:`tlw.design.sweeps.load_mass_variants`); ``supply_factor`` and
#: ``friction_factor`` scale the supply pressure and both friction coefficients of the base
#: plant (an alternative to the absolute ``supply_pressure_Pa``, ``coulomb_friction_N``);
#: ``noise_scale`` scales the stand's position, pressure and force noise sigmas.
RANGE_KEYS = ("mass_factor", "external_force_N", "supply_pressure_Pa", "supply_factor",
              "coulomb_friction_N", "viscous_friction_N_s_per_m", "friction_factor",
              "noise_scale")
#: Most quantities varied at once (2**6 = 64 corners).
MAX_VARIED = 6
#: Most scenarios of one study (nominal, corners, grid and Monte Carlo together); each is one
#: closed-loop run per controller on the nonlinear plant, about a second each.
MAX_SCENARIOS = 100_000
#: Ranges of a definition that names none: 2**5 = 32 corners.
DEFAULT_RANGES = FrozenMapping({
    "mass_factor": (0.5, 2.0), "external_force_N": (-1000.0, 1000.0),
    "supply_factor": (0.9, 1.1), "friction_factor": (0.5, 2.0), "noise_scale": (0.5, 2.0)})
_EXCLUSIVE = (("supply_pressure_Pa", "supply_factor"), ("coulomb_friction_N", "friction_factor"),
              ("viscous_friction_N_s_per_m", "friction_factor"))
_NONNEGATIVE = ("coulomb_friction_N", "viscous_friction_N_s_per_m", "noise_scale")
_POSITIVE = ("mass_factor", "supply_pressure_Pa", "supply_factor", "friction_factor")
_TOP_KEYS = ("controllers", "seed", "n_montecarlo", "ranges", "grid", "scenario", "model_file")
_SCENARIO_KEYS = tuple(f.name for f in fields(Scenario) if f.name != "reference_m")


def _number(where: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not np.isfinite(v):
        raise StudyError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def _count(where: str, v, low: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise StudyError(f"{where}: expected an integer >= {low}, got {v!r}")
    return int(v)


_SCENARIO_TYPES = {f.name: str(f.type) for f in fields(Scenario)}


def _check_scenario_value(key: str, value) -> None:
    """A scenario setting of the type its field declares (a number, a flag, or null)."""
    kind = _SCENARIO_TYPES.get(key, "")
    if value is None:
        if "None" not in kind:
            raise StudyError(f"scenario.{key}: expected a value, got none")
        return
    if kind.startswith("bool"):
        if not isinstance(value, bool):
            raise StudyError(f"scenario.{key}: expected true or false, got {value!r}")
    elif kind.startswith(("float", "int")):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise StudyError(f"scenario.{key}: expected a number, got {value!r}")
        if kind.startswith("int") and not isinstance(value, int):
            raise StudyError(f"scenario.{key}: expected an integer, got {value!r}")
        if not np.isfinite(value):
            raise StudyError(f"scenario.{key}: expected a finite number, got {value!r}")


@dataclass(frozen=True, eq=False)
class StudyDefinition:
    """A robustness study, validated on construction (see the module docstring).

    Attributes
    ----------
    controllers : tuple of str
        Names of :data:`tlw.design.catalogue.CONTROLLER_NAMES`.
    scenario : Scenario
        The nominal closed-loop task; every scenario runs it with its own noise seed. Default
        ``tlw design``'s: a 10 mm step from mid-stroke, run until the stroke has come to rest
        (2 s to 40 s), so that a run is judged on where it ends, not where a fixed record
        stops.
    ranges : mapping name -> (lo, hi)
        Box of the varied quantities, names of :data:`RANGE_KEYS` in their units.
    grid : mapping name -> int
        Points per grid axis (>= 2); each axis must have a range.
    n_montecarlo : int
        Number of Monte-Carlo draws (>= 0).
    seed : int
        Seed of the draws and the noise seeds (>= 0).
    model_file : str or None
        A grey-box model file whose identified parameters are drawn in the Monte Carlo.
    """

    controllers: tuple[str, ...] = ("pi", "lqr")
    scenario: Scenario = field(default_factory=lambda: DEFAULT_SCENARIO)
    ranges: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_RANGES))
    grid: Mapping[str, int] = field(default_factory=lambda: {"mass_factor": 3})
    n_montecarlo: int = 20
    seed: int = 0
    model_file: str | None = None

    def __post_init__(self) -> None:
        ctl = self.controllers
        if isinstance(ctl, str) or not ctl:
            raise StudyError(f"controllers: expected a non-empty list of names, got {ctl!r}")
        for name in ctl:
            if name not in CONTROLLER_NAMES:
                raise StudyError(f"controllers: unknown controller {name!r}; expected some of "
                                 f"{list(CONTROLLER_NAMES)}")
        if len(set(ctl)) != len(ctl):
            raise StudyError(f"controllers: expected distinct names, got {list(ctl)}")
        object.__setattr__(self, "controllers", tuple(ctl))
        if not isinstance(self.scenario, Scenario) or self.scenario.reference_m is not None:
            raise StudyError("scenario: expected a step Scenario (no explicit reference)")
        ranges = {}
        for key, value in dict(self.ranges).items():
            if key not in RANGE_KEYS:
                raise StudyError(f"ranges: unknown quantity {key!r}; expected some of {list(RANGE_KEYS)}")
            if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)) \
                    or len(value) != 2:
                raise StudyError(f"ranges.{key}: expected [lo, hi], got {value!r}")
            lo, hi = (_number(f"ranges.{key}", v) for v in value)
            if lo > hi:
                raise StudyError(f"ranges.{key}: expected lo <= hi, got [{lo}, {hi}]")
            if (key in _POSITIVE and lo <= 0) or (key in _NONNEGATIVE and lo < 0):
                raise StudyError(f"ranges.{key}: expected {'positive' if key in _POSITIVE else 'non-negative'} "
                                 f"bounds, got [{lo}, {hi}]")
            ranges[key] = (lo, hi)
        for a, b in _EXCLUSIVE:
            if a in ranges and b in ranges:
                raise StudyError(f"ranges: give {a!r} or {b!r}, not both")
        varied = [k for k in RANGE_KEYS if k in ranges and ranges[k][0] < ranges[k][1]]
        if len(varied) > MAX_VARIED:
            raise StudyError(f"ranges: expected at most {MAX_VARIED} varied quantities "
                             f"(2**{MAX_VARIED} corners), got {len(varied)}: {varied}")
        object.__setattr__(self, "ranges", FrozenMapping({k: ranges[k] for k in RANGE_KEYS if k in ranges}))
        grid = {}
        for key, n in dict(self.grid).items():
            if key not in ranges:
                raise StudyError(f"grid.{key}: expected a quantity with a range, got none for {key!r}")
            grid[key] = _count(f"grid.{key}", n, 2)
        object.__setattr__(self, "grid", FrozenMapping(grid))
        object.__setattr__(self, "n_montecarlo", _count("n_montecarlo", self.n_montecarlo, 0))
        n_grid = 1
        for n in grid.values():
            n_grid *= n
        total = 1 + 2 ** len(varied) + (n_grid if grid else 0) + self.n_montecarlo
        if total > MAX_SCENARIOS:
            raise StudyError(f"study: {total:,} scenarios (grid {n_grid if grid else 0:,}, "
                             f"n_montecarlo {self.n_montecarlo:,}) is more than the "
                             f"{MAX_SCENARIOS:,} one study may run; use fewer grid points or draws")
        object.__setattr__(self, "seed", _count("seed", self.seed, 0))
        if self.model_file is not None:
            object.__setattr__(self, "model_file", str(self.model_file))

    def __reduce__(self):          # rebuilt through __init__, which validates
        return (StudyDefinition.from_dict, (self.to_dict(),))

    @property
    def varied(self) -> tuple[str, ...]:
        """The varied quantities (``lo < hi``), in the order of :data:`RANGE_KEYS`."""
        return tuple(k for k, (lo, hi) in self.ranges.items() if lo < hi)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "StudyDefinition":
        """From ``data``, a TOML-like dict: the attribute names, ``scenario`` a table of
        :class:`~tlw.design.runner.Scenario` fields (default: the class default's)."""
        if not isinstance(data, Mapping):
            raise StudyError(f"study: expected a table, got {type(data).__name__}")
        for key in data:
            if key not in _TOP_KEYS:
                raise StudyError(f"study: unknown key {key!r}; expected some of {list(_TOP_KEYS)}")
        kwargs = dict(data)
        if "scenario" in kwargs:
            table = kwargs["scenario"]
            if not isinstance(table, Mapping):
                raise StudyError(f"scenario: expected a table, got {table!r}")
            for key in table:
                if key not in _SCENARIO_KEYS:
                    raise StudyError(f"scenario: unknown key {key!r}; expected some of {list(_SCENARIO_KEYS)}")
            base = cls().scenario.settings()
            base.pop("reference")
            for key, value in table.items():
                _check_scenario_value(key, value)
            try:
                kwargs["scenario"] = Scenario(**{**base, **table})
            except (ValueError, TypeError) as exc:
                raise StudyError(f"scenario: {exc}") from None
        if "controllers" in kwargs and not isinstance(kwargs["controllers"], str):
            kwargs["controllers"] = tuple(kwargs["controllers"])
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, source: str | Path | Mapping[str, Any]) -> "StudyDefinition":
        """From ``source``, a TOML file (its top level, or its ``[study]`` table) or an already
        parsed dict."""
        if isinstance(source, Mapping):
            return cls.from_dict(source)
        data = read_toml(source, what="study definition", error=StudyError)
        return cls.from_dict(data.get("study", data) if isinstance(data.get("study"), Mapping) else data)

    def to_dict(self) -> dict[str, Any]:
        """The inverse of :meth:`from_dict` (plain JSON/TOML types)."""
        scenario = self.scenario.settings()
        scenario.pop("reference")
        out = {"controllers": list(self.controllers), "seed": self.seed,
               "n_montecarlo": self.n_montecarlo,
               "ranges": {k: [lo, hi] for k, (lo, hi) in self.ranges.items()},
               "grid": dict(self.grid), "scenario": scenario}
        if self.model_file is not None:
            out["model_file"] = self.model_file
        return out


@dataclass(frozen=True, eq=False)
class ScenarioSpec:
    """One plant of a study: the values of the quantities it sets and its noise seed.

    ``scenario_id`` names it in the study; ``kind`` is "nominal", "corner", "grid" or
    "montecarlo".

    ``values`` holds the quantities of :data:`RANGE_KEYS` that differ from the base plant;
    ``identified`` the drawn grey-box parameters (short names of
    :data:`tlw.identify.greybox_params.FREE_PARAMETERS`, SI units).
    """

    scenario_id: str
    kind: str
    values: Mapping[str, float]
    seed: int
    identified: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", FrozenMapping(dict(self.values)))
        object.__setattr__(self, "identified", FrozenMapping(dict(self.identified)))

    def __reduce__(self):          # rebuilt through __init__, which validates
        return (ScenarioSpec, (self.scenario_id, self.kind, dict(self.values), self.seed,
                               dict(self.identified)))

    def to_dict(self) -> dict[str, Any]:
        return {"scenario_id": self.scenario_id, "kind": self.kind, "values": dict(self.values),
                "seed": self.seed, "identified": unit_keyed(self.identified)}


def _noise_seed(seed: int, scenario_id: str) -> int:
    return zlib.crc32(f"{seed}:{scenario_id}".encode("utf-8")) & 0x7FFFFFFF


def identified_distribution(definition: StudyDefinition) -> IdentifiedDistribution | None:
    """The distribution the Monte-Carlo draws of the study ``definition`` take the identified
    parameters from (None without a model file); see :mod:`tlw.report.identified`."""
    if definition.model_file is None:
        return None
    return IdentifiedDistribution.from_file(definition.model_file)


def scenarios(definition: StudyDefinition, *,
              distribution: IdentifiedDistribution | None = None) -> list[ScenarioSpec]:
    """The scenarios of a study: nominal, corners, grid, Monte Carlo (the module docstring).

    Deterministic for a definition; the ids and the plants of the first ``n`` Monte-Carlo
    draws do not depend on ``n_montecarlo``. ``distribution``: the one of the definition's
    model file, already loaded (its counts of draws and rejections grow); default loaded here.
    """
    d = definition
    fixed = {k: lo for k, (lo, hi) in d.ranges.items() if lo == hi}
    varied = d.varied
    out = [ScenarioSpec("nominal", "nominal", fixed, int(d.scenario.seed))]
    width = max(2, len(str(2 ** len(varied) - 1)))
    for j in range(2 ** len(varied)):
        sid = f"corner-{j:0{width}d}"
        vals = {k: d.ranges[k][(j >> i) & 1] for i, k in enumerate(varied)}
        out.append(ScenarioSpec(sid, "corner", {**fixed, **vals}, _noise_seed(d.seed, sid)))
    if d.grid:
        axes = [[(k, float(v)) for v in np.linspace(*d.ranges[k], n)] for k, n in d.grid.items()]
        points = list(itertools.product(*axes))
        width = max(2, len(str(len(points) - 1)))
        for j, point in enumerate(points):
            sid = f"grid-{j:0{width}d}"
            out.append(ScenarioSpec(sid, "grid", {**fixed, **dict(point)}, _noise_seed(d.seed, sid)))
    dist = distribution
    if dist is None and d.n_montecarlo:
        dist = identified_distribution(d)
    for i in range(d.n_montecarlo):
        sid = f"mc-{i:03d}"
        rng = np.random.default_rng(np.random.SeedSequence(d.seed, spawn_key=(1, i)))
        vals = {k: float(rng.uniform(*d.ranges[k])) for k in varied}
        ident = dist.draw(rng)[0] if dist is not None else {}
        out.append(ScenarioSpec(sid, "montecarlo", {**fixed, **vals}, _noise_seed(d.seed, sid), ident))
    return out


def plant_for(spec: ScenarioSpec, base: PlantParams) -> PlantParams:
    """The plant of a scenario: ``base`` with the identified draws, then the load mass, the
    external force, supply, friction and noise of ``spec.values`` applied in that order."""
    v = spec.values
    params = base
    if spec.identified:
        free = resolve_free(tuple(spec.identified), params)
        params = apply_to_params(params, free, [spec.identified[f.name] for f in free])
    if "mass_factor" in v and v["mass_factor"] != 1.0:
        params = load_mass_variants(params, [v["mass_factor"]])[0][1]
    if "external_force_N" in v:
        params = params.with_load(external_force_N=v["external_force_N"])
    if "supply_pressure_Pa" in v or "supply_factor" in v:
        p = v.get("supply_pressure_Pa", params.supply.supply_pressure_Pa * v.get("supply_factor", 1.0))
        params = params.replace("supply", supply_pressure_Pa=p)
    cyl = params.cylinder
    f = v.get("friction_factor", 1.0)
    coulomb = v.get("coulomb_friction_N", cyl.coulomb_friction_N * f)
    viscous = v.get("viscous_friction_N_s_per_m", cyl.viscous_friction_N_s_per_m * f)
    if (coulomb, viscous) != (cyl.coulomb_friction_N, cyl.viscous_friction_N_s_per_m):
        params = params.replace("cylinder", coulomb_friction_N=coulomb,
                                viscous_friction_N_s_per_m=viscous)
    s = v.get("noise_scale", 1.0)
    if s != 1.0:
        st = params.stand
        params = params.replace("stand", position_noise_m=st.position_noise_m * s,
                                pressure_noise_Pa=st.pressure_noise_Pa * s,
                                force_noise_N=st.force_noise_N * s)
    return params
