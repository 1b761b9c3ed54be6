"""A user's plant as an FMI 2.0 FMU, stepped one sample at a time in place of the built-in plant.

:class:`FmuPlant` loads an FMU through fmpy and maps the workbench's signals and parameters
onto the FMU's variables (:class:`FmuMap`, read from a TOML file):

- inputs ``command_V`` (required) and ``external_force_N`` (optional), held over each step;
- outputs ``stroke_m`` (required), ``stroke_rate_m_per_s``, ``pressure_1_Pa`` and
  ``pressure_2_Pa`` (optional: without the pressures the runner measures the holding
  pressures, as for the linear plant);
- parameter-set keys ``section.key`` (as in the parameter file, e.g. ``load.payload_kg``) to
  FMU parameters, set as start values before initialisation;
- optionally the FMU parameter that holds the initial stroke (without it the FMU starts in its
  own initial state) and the one that holds the integrator's tolerance.

A co-simulation FMU brings its solver: one ``fmi2DoStep`` per sample. A model-exchange FMU is
integrated by the workbench (:mod:`tlw.plant.fmu_me`: CVode through fmpy, at the run's
tolerance, with the FMU's time and state events; fixed-step RK4 where CVode is not
available). An FMU offering both is run as co-simulation unless ``interface="model exchange"``
is asked for; the runner and the study see no difference.

Units: each workbench quantity is SI (V, N, m, m/s, Pa; a parameter in the unit its key ends
in, e.g. ``payload_kg``: kg). Without a scale in the map, the unit the FMU declares for the
variable (its ``unit``, or its declared type's) decides: the SI unit, or no unit declared
(taken as SI), is used as it is; a known unit (mm, bar, kN, g, ...,
:data:`tlw.plant.fmu_units.CONVERTIBLE`) is converted with its exact factor; any other is
refused. An explicit scale in the map overrides the FMU's unit: an input is sent as
``scale * value``, an output read as ``scale * fmu_value + offset``, a parameter sent as
``scale * value``; the initial stroke is sent in the FMU's stroke units,
``(stroke - offset) / scale``. :meth:`FmuPlant.describe` lists each conversion, each scale
(with the unit the FMU declares) and each variable taken as SI for want of a unit. The map's
file looks like::

    [inputs]
    command_V = { name = "valve_in", scale = 0.1 }     # 0..1 of full opening per volt
    [outputs]
    stroke_m = { name = "x", offset = 2.0 }            # the FMU's position is about mid-stroke
    stroke_rate_m_per_s = "v"
    [parameters]
    "load.payload_kg" = "m_payload"
    [initial]
    stroke = "x0"
    tolerance = "rtol"

Without a map file the names are those of the workbench's own FMU
(:func:`tlw.export.fmu.write_plant_fmu`): ``u``, ``F_ext``, ``S_AB``, ``S_AB_rate``, ``p1``,
``p2``, every parameter of the vector by its own name, ``initial_stroke_m`` and
``integrator_rtol``. Everything is checked when the FMU is loaded; an error names the
variable or key that could not be mapped, or whose unit does not fit.
"""

from __future__ import annotations

import ctypes
import hashlib
import math
import shutil
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from tlw.plant.errors import TlwError
from tlw.plant.layout import PARAMETER_ENCODINGS, PARAMETER_FIELDS
from tlw.plant.params import PlantParams, load_params, params_to_dict
from .fmu_me import SOLVERS, ModelExchangeStepper, RK4_SUBSTEPS, cvode_available
from .fmu_units import SIGNAL_UNITS, UnitMismatch, declared_unit, resolve_unit, si_unit_of_key
from .frozen_mapping import FrozenMapping

__all__ = ["FmuPlantError", "Signal", "FmuMap", "FmuPlant", "INPUTS", "OUTPUTS",
           "DEFAULT_MAP", "MARGINS_NOTE", "INTERFACES", "load_fmu_map", "unmapped_changes"]

#: What a design or study on an FMU says of its margins: an FMU offers no linearisation.
MARGINS_NOTE = "margins: on the built-in plant's linearisation; the FMU is used for the nonlinear runs"
#: The workbench's inputs and outputs; the first of each is required.
INPUTS = ("command_V", "external_force_N")
OUTPUTS = ("stroke_m", "stroke_rate_m_per_s", "pressure_1_Pa", "pressure_2_Pa")
#: Parameters the workbench applies itself (measurement chain) or sends as an input.
_HANDLED_BY_WORKBENCH = ("stand.", "load.external_force_N")
#: The FMI 2.0 interfaces an FMU may offer, the first preferred when it offers both.
INTERFACES = ("co-simulation", "model exchange")
#: The model-exchange integrator's relative tolerance when the run gives none.
DEFAULT_ME_RTOL = 1e-6


class FmuPlantError(TlwError, ValueError):
    """An FMU that cannot be used as the plant: unreadable, unmapped, or failing."""


@dataclass(frozen=True)
class Signal:
    """One mapped quantity: the FMU variable ``name``, ``scale`` (None: from the unit the FMU
    declares) and (outputs) ``offset`` [SI]."""

    name: str
    scale: float | None = None
    offset: float = 0.0


@dataclass(frozen=True)
class FmuMap:
    """Workbench signals and parameter keys -> FMU variables (see the module docstring).

    Attributes
    ----------
    inputs, outputs : mapping of workbench signal -> Signal
    parameters : mapping of parameter-set key ``section.key`` -> Signal
    initial_stroke : FMU parameter set to the initial stroke, or None
    tolerance : FMU parameter set to the runner's integrator tolerance, or None
    source : where the map came from
    """

    inputs: Mapping[str, Signal]
    outputs: Mapping[str, Signal]
    parameters: Mapping[str, Signal] = field(default_factory=dict)
    initial_stroke: str | None = None
    tolerance: str | None = None
    source: str = "default"

    def __post_init__(self) -> None:
        for name in ("inputs", "outputs", "parameters"):
            object.__setattr__(self, name, FrozenMapping(dict(getattr(self, name))))
        where = f"FMU map {self.source}"
        for group, allowed in (("inputs", INPUTS), ("outputs", OUTPUTS)):
            table = getattr(self, group)
            for key in table:
                if key not in allowed:
                    raise FmuPlantError(f"{where}: [{group}] {key!r}: expected one of {list(allowed)}")
            if allowed[0] not in table:
                raise FmuPlantError(f"{where}: [{group}] {allowed[0]!r} is required")
        known = {f"{s}.{k}" for s, keys in params_to_dict(load_params()).items() for k in keys}
        for key in self.parameters:
            if key not in known:
                raise FmuPlantError(f"{where}: [parameters] {key!r}: not a key of the parameter "
                                    f"set (expected section.key, e.g. 'load.payload_kg')")
            if key.startswith(_HANDLED_BY_WORKBENCH):
                raise FmuPlantError(f"{where}: [parameters] {key!r}: applied by the workbench "
                                    f"(measurement chain, or the external_force_N input), not the FMU")
        for key, sig in (*self.inputs.items(), *self.outputs.items(), *self.parameters.items()):
            scale = 1.0 if sig.scale is None else sig.scale
            if not (math.isfinite(scale) and scale != 0.0 and math.isfinite(sig.offset)):
                raise FmuPlantError(f"{where}: {key!r}: expected a finite non-zero scale and a "
                                    f"finite offset, got {sig.scale!r}, {sig.offset!r}")

    def __reduce__(self):              # mapping proxies do not pickle: rebuild from dicts
        return (FmuMap, (dict(self.inputs), dict(self.outputs), dict(self.parameters),
                         self.initial_stroke, self.tolerance, self.source))

    def mapped_names(self) -> dict[str, str]:
        """FMU variable name -> the workbench quantity mapped onto it."""
        out = {}
        for table in (self.inputs, self.outputs, self.parameters):
            out.update({sig.name: key for key, sig in table.items()})
        out.update({n: k for k, n in (("initial stroke", self.initial_stroke),
                                      ("tolerance", self.tolerance)) if n})
        return out


def _default_map() -> FmuMap:
    params = {f"{section}.{key}": Signal(f"{section}.{key}")
              for name, section, key in PARAMETER_FIELDS if name != "F_EXT"}
    return FmuMap({"command_V": Signal("u"), "external_force_N": Signal("F_ext")},
                  {"stroke_m": Signal("S_AB"), "stroke_rate_m_per_s": Signal("S_AB_rate"),
                   "pressure_1_Pa": Signal("p1"), "pressure_2_Pa": Signal("p2")},
                  params, "initial_stroke_m", "integrator_rtol", "default (the workbench's FMU)")


DEFAULT_MAP = _default_map()


def _signal(where: str, value) -> Signal:
    if isinstance(value, str):
        return Signal(value)
    if isinstance(value, dict):
        extra = set(value) - {"name", "scale", "offset"}
        if extra or not isinstance(value.get("name"), str):
            raise FmuPlantError(f"{where}: expected a variable name or {{ name = ..., scale = ..., "
                                f"offset = ... }}, got {value!r}")
        try:
            scale = value.get("scale")
            return Signal(value["name"], None if scale is None else float(scale),
                          float(value.get("offset", 0.0)))
        except (TypeError, ValueError):
            raise FmuPlantError(f"{where}: scale and offset must be numbers, got {value!r}") from None
    raise FmuPlantError(f"{where}: expected a variable name or a table, got {value!r}")


def load_fmu_map(path: str | Path | None) -> FmuMap:
    """The :class:`FmuMap` of the TOML file ``path`` (module docstring); None:
    :data:`DEFAULT_MAP`."""
    if path is None:
        return DEFAULT_MAP
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FmuPlantError(f"--fmu-map: cannot read {p} ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise FmuPlantError(f"--fmu-map: {p}: not TOML ({exc})") from None
    extra = set(data) - {"inputs", "outputs", "parameters", "initial"}
    if extra:
        raise FmuPlantError(f"FMU map {p}: unknown table(s) {sorted(extra)}; expected inputs, "
                            f"outputs, parameters, initial")
    tables = {}
    for group in ("inputs", "outputs", "parameters"):
        t = data.get(group, {})
        if not isinstance(t, dict):
            raise FmuPlantError(f"FMU map {p}: [{group}] must be a table")
        tables[group] = {k: _signal(f"FMU map {p}: [{group}] {k}", v) for k, v in t.items()}
    initial = data.get("initial", {})
    extra = set(initial) - {"stroke", "tolerance"}
    if extra or not all(isinstance(v, str) for v in initial.values()):
        raise FmuPlantError(f"FMU map {p}: [initial] expected stroke = NAME and/or tolerance = "
                            f"NAME, got {initial!r}")
    return FmuMap(tables["inputs"], tables["outputs"], tables["parameters"],
                  initial.get("stroke"), initial.get("tolerance"), str(p))


def _flat(params: PlantParams) -> dict[str, object]:
    return {f"{s}.{k}": v for s, keys in params_to_dict(params).items() for k, v in keys.items()}


def unmapped_changes(fmu_map: FmuMap, params: PlantParams, nominal: PlantParams) -> list[str]:
    """Parameter keys in which ``params`` differs from ``nominal`` that neither the map
    ``fmu_map`` nor the workbench (measurement chain, external force input) applies: a run on the FMU would not
    see those changes."""
    a, b = _flat(params), _flat(nominal)
    out = []
    for key, value in a.items():
        if value == b.get(key) or key in fmu_map.parameters or key.startswith("stand."):
            continue
        if key == "load.external_force_N" and "external_force_N" in fmu_map.inputs:
            continue
        out.append(key)
    return out


def _first_line(exc: Exception) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _restore(path, fmu_map, interface, solver):
    return FmuPlant(path, fmu_map, interface=interface, solver=solver)


class FmuPlant:
    """An FMI 2.0 FMU stepped as the plant (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    fmu_map : FmuMap, str, Path or None
        The map, or the path of its TOML file; None: the workbench FMU's names.
    interface : {"co-simulation", "model exchange"} or None
        Which of the FMU's interfaces to run; None: co-simulation where the FMU offers it,
        else model exchange.
    solver : {"auto", "cvode", "rk4"}
        The model-exchange integrator: CVode (fmpy's SUNDIALS), fixed-step RK4 with
        :data:`tlw.plant.fmu_me.RK4_SUBSTEPS` sub-steps per sample, or "auto" (CVode where it
        loads, else RK4). Not used for co-simulation.

    Notes
    -----
    The FMU is unzipped and its model description checked against the map here; the binary
    is loaded on the first :meth:`instantiate` (so that an FmuPlant sent to another process
    loads its own instance there: it pickles as its path, map, interface and solver).
    """

    def __init__(self, path: str | Path, fmu_map: FmuMap | str | Path | None = None, *,
                 interface: str | None = None, solver: str = "auto") -> None:
        self.path = Path(path)
        self.map = fmu_map if isinstance(fmu_map, FmuMap) else load_fmu_map(fmu_map)
        if interface is not None and interface not in INTERFACES:
            raise FmuPlantError(f"interface: expected one of {list(INTERFACES)} or None, got {interface!r}")
        if solver not in SOLVERS:
            raise FmuPlantError(f"solver: expected one of {list(SOLVERS)}, got {solver!r}")
        try:
            from fmpy import read_model_description
        except ImportError:
            raise FmuPlantError("--plant-fmu needs fmpy: pip install fmpy") from None
        if not self.path.is_file():
            raise FmuPlantError(f"--plant-fmu: no file {self.path}")
        try:
            md = read_model_description(str(self.path), validate=False)
        except Exception as exc:       # fmpy raises plain exceptions for a bad archive
            raise FmuPlantError(f"--plant-fmu: {self.path} is not a readable FMU "
                                f"({_first_line(exc)})") from None
        if md.fmiVersion != "2.0":
            raise FmuPlantError(f"{self.path.name}: expected an FMI 2.0 FMU, got FMI {md.fmiVersion}")
        offered = [k for k, part in zip(INTERFACES, (md.coSimulation, md.modelExchange)) if part]
        if not offered:
            raise FmuPlantError(f"{self.path.name}: offers neither co-simulation nor model exchange")
        if interface is not None and interface not in offered:
            raise FmuPlantError(f"{self.path.name}: interface {interface!r} asked for; the FMU "
                                f"offers {' and '.join(offered)} only")
        self.interface = interface or offered[0]
        self.is_model_exchange = self.interface == "model exchange"
        self.solver = solver
        if self.is_model_exchange:
            self.solver = ("cvode" if cvode_available() else "rk4") if solver == "auto" else solver
            if self.solver == "cvode" and not cvode_available():
                raise FmuPlantError(f"{self.path.name}: solver 'cvode' asked for, but fmpy's "
                                    f"SUNDIALS libraries do not load here (use solver='rk4')")
        self._interface_spec = md.modelExchange if self.is_model_exchange else md.coSimulation
        self.model_description = md
        self.sha256 = hashlib.sha256(self.path.read_bytes()).hexdigest()
        self.guid = md.guid
        self.model_name = md.modelName
        self._vars = {v.name: v for v in md.modelVariables}
        self.unit_notes: list[str] = []
        self._check()
        self._slave = None
        self._me = None
        self._unzipped = None
        self._fresh = True

    # -------------------------------------------------------------- load-time checks
    def _where(self) -> str:
        return f"{self.path.name} (map {self.map.source})"

    def _var(self, what: str, name: str, causalities: tuple[str, ...], types=("Real",)):
        v = self._vars.get(name)
        where = self._where()
        if v is None:
            raise FmuPlantError(f"{where}: {what} is mapped to {name!r}, which the FMU does not have")
        if v.causality not in causalities:
            raise FmuPlantError(f"{where}: {what} is mapped to {name!r}, whose causality is "
                                f"{v.causality!r}; expected {' or '.join(causalities)}")
        if v.type not in types:
            raise FmuPlantError(f"{where}: {what} is mapped to {name!r} of type {v.type}; "
                                f"expected {' or '.join(types)}")
        return v

    def _factor(self, key: str, v, sig: Signal, si_unit: str | None, override: str) -> float:
        """SI per FMU unit of ``v`` mapped onto ``key`` (1 for an explicit scale, which the
        caller applies); notes what was assumed or converted."""
        unit = declared_unit(v) if v.type == "Real" else None
        shown = "no unit" if si_unit is None else si_unit
        if sig.scale is not None:
            said = f"declares {unit!r}" if unit else "declares no unit"
            self.unit_notes.append(f"{key} <- {v.name}: the map's scale {sig.scale:g} (the FMU "
                                   f"{said}; expected {shown})")
            return 1.0
        try:
            factor = resolve_unit(unit, si_unit)
        except UnitMismatch as exc:
            raise FmuPlantError(f"{self._where()}: {key} is mapped to {v.name!r}, {exc}; to "
                                f"override, give it an explicit scale in the map: {override}") from None
        if unit is None and si_unit is not None:
            self.unit_notes.append(f"{key} <- {v.name}: no unit declared, taken as {si_unit}")
        elif factor != 1.0:
            self.unit_notes.append(f"{key} <- {v.name}: converted from {unit} to {si_unit} "
                                   f"(x {factor:g})")
        return factor

    def _check(self) -> None:
        m = self.map

        def override(table: str, key: str, name: str) -> str:
            shown = f'"{key}"' if "." in key else key
            return f'[{table}] {shown} = {{ name = "{name}", scale = ... }}'

        self._in, in_scale = {}, []
        for k, s in m.inputs.items():
            v = self._var(f"input {k}", s.name, ("input",))
            f = self._factor(k, v, s, SIGNAL_UNITS[k], override("inputs", k, s.name))
            self._in[k] = (v, s)
            in_scale.append(s.scale if s.scale is not None else 1.0 / f)
        self._out, out_scale = {}, {}
        for k, s in m.outputs.items():
            v = self._var(f"output {k}", s.name, ("output", "local"))
            f = self._factor(k, v, s, SIGNAL_UNITS[k], override("outputs", k, s.name))
            self._out[k] = (v, s)
            out_scale[k] = s.scale if s.scale is not None else f
        self._par = {}
        for key, s in m.parameters.items():
            v = self._var(f"parameter {key}", s.name, ("parameter", "input"),
                          ("Real", "Integer", "Enumeration", "Boolean"))
            if (v.type != "Real" and key.split(".")[1] not in PARAMETER_ENCODINGS
                    and s.scale not in (None, 1.0)):
                raise FmuPlantError(f"{self.path.name}: parameter {key}: {s.name!r} is {v.type}; "
                                    f"expected no scale")
            f = self._factor(key, v, s, si_unit_of_key(key), override("parameters", key, s.name))
            self._par[key] = (v, s.scale if s.scale is not None else 1.0 / f)
        stroke = m.outputs["stroke_m"]
        self._init = self._init_scale = None
        if m.initial_stroke:
            self._init = self._var("the initial stroke", m.initial_stroke, ("parameter",))
            if stroke.scale is not None:             # the stroke's explicit scale, as before
                self._init_scale = stroke.scale
            else:
                self._init_scale = self._factor("the initial stroke", self._init, Signal(self._init.name),
                                                "m", override("outputs", "stroke_m", stroke.name))
        self._tol = (self._var("the tolerance", m.tolerance, ("parameter",)) if m.tolerance else None)
        self.has_pressures = "pressure_1_Pa" in self._out and "pressure_2_Pa" in self._out
        if ("pressure_1_Pa" in self._out) != ("pressure_2_Pa" in self._out):
            raise FmuPlantError(f"{self._where()}: map both pressure_1_Pa and pressure_2_Pa, or neither")
        self.has_force_input = "external_force_N" in self._in
        self._in_vr = (ctypes.c_uint32 * len(self._in))(*(v.valueReference for v, _ in self._in.values()))
        self._in_scale = in_scale
        self._in_val = (ctypes.c_double * len(self._in))()
        self._in_discrete = any(v.variability == "discrete" for v, _ in self._in.values())
        self._out_vr = (ctypes.c_uint32 * len(self._out))(*(v.valueReference for v, _ in self._out.values()))
        self._out_map = [(OUTPUTS.index(k), out_scale[k], s.offset) for k, (_, s) in self._out.items()]
        self._out_val = (ctypes.c_double * len(self._out))()

    def __reduce__(self):              # the path and map travel; each process loads its own
        return (_restore, (str(self.path), self.map, self.interface, self.solver))

    def describe(self) -> dict:
        """What a run's settings record of the FMU: file, its SHA-256, model name, GUID, map,
        interface, solver and the units assumed or converted."""
        if self.is_model_exchange:
            solver = ("CVode (BDF) at the run's relative tolerance" if self.solver == "cvode"
                      else f"RK4, {RK4_SUBSTEPS} fixed sub-steps per sample")
        else:
            solver = "the FMU's own (fmi2DoStep once per sample)"
        return {"file": str(self.path), "sha256": self.sha256, "model_name": self.model_name,
                "guid": self.guid, "map": self.map.source, "interface": self.interface,
                "solver": solver, "units": list(self.unit_notes)}

    def check_params(self, params: PlantParams, nominal: PlantParams) -> None:
        """FmuPlantError if ``params`` changes, from ``nominal``, a parameter the map does not
        carry to the FMU (a robustness case the FMU would not see)."""
        missing = unmapped_changes(self.map, params, nominal)
        if missing:
            raise FmuPlantError(f"{self._where()}: the run changes "
                                f"{', '.join(missing)}, which no FMU parameter is mapped to "
                                f"(map it in [parameters] of the --fmu-map file)")

    # -------------------------------------------------------------- lifecycle
    def _load(self) -> None:
        from fmpy import extract
        from fmpy.fmi2 import FMU2Model, FMU2Slave
        md = self.model_description
        self._unzipped = extract(str(self.path))
        kind = FMU2Model if self.is_model_exchange else FMU2Slave
        try:
            self._slave = kind(guid=md.guid, unzipDirectory=self._unzipped,
                               modelIdentifier=self._interface_spec.modelIdentifier,
                               instanceName="tlw_plant")
            self._slave.instantiate()
        except Exception as exc:
            self._slave = None
            self._cleanup_dir()
            raise FmuPlantError(f"{self.path.name}: cannot load its {self.interface} binary on "
                                f"this platform ({_first_line(exc)})") from None

    def _cleanup_dir(self) -> None:
        if self._unzipped is not None:
            shutil.rmtree(self._unzipped, ignore_errors=True)
            self._unzipped = None

    def _call(self, what: str, fn, *args):
        try:
            return fn(*args)
        except FmuPlantError:
            raise
        except Exception as exc:       # fmpy raises FMICallException on a non-OK status
            raise FmuPlantError(f"{self.path.name}: {what} failed ({_first_line(exc)})") from None

    def _set(self, v, value: float, what: str) -> None:
        s = self._slave
        if v.type == "Real":
            self._call(f"setting {what} ({v.name})", s.setReal, [v.valueReference], [float(value)])
        elif v.type == "Boolean":
            self._call(f"setting {what} ({v.name})", s.setBoolean, [v.valueReference], [bool(value)])
        else:
            self._call(f"setting {what} ({v.name})", s.setInteger, [v.valueReference], [int(value)])

    def instantiate(self, params: PlantParams, initial_stroke_m: float, *,
                    tolerance: float | None = None, external_force_N: float | None = None) -> None:
        """Set up a run: the mapped parameters of ``params`` as start values, the initial
        stroke ``initial_stroke_m`` [m] (if mapped), the ``tolerance`` (sent to the mapped
        parameter; for model exchange also the integrator's relative tolerance, default
        :data:`DEFAULT_ME_RTOL`), then initialise with the inputs at zero command and
        ``external_force_N`` [N] (default the parameter set's)."""
        if self._slave is not None and not self._fresh:
            try:
                self._slave.reset()
            except Exception:          # an instance in error may refuse to reset: load anew
                self.close()
        if self._slave is None:
            self._load()
        self._fresh = False
        self._me = None
        flat = _flat(params)
        for key, (v, scale) in self._par.items():
            value = flat[key]
            name = key.split(".")[1]
            if name in PARAMETER_ENCODINGS and isinstance(value, str):
                value = PARAMETER_ENCODINGS[name][value]
            self._set(v, scale * value if v.type == "Real" else value, f"parameter {key}")
        if self._init is not None:
            offset = self.map.outputs["stroke_m"].offset
            self._set(self._init, (initial_stroke_m - offset) / self._init_scale, "the initial stroke")
        if self._tol is not None and tolerance is not None:
            self._set(self._tol, tolerance, "the tolerance")
        force = params.load.external_force_N if external_force_N is None else external_force_N
        if force and not self.has_force_input:
            raise FmuPlantError(f"{self._where()}: an external force "
                                f"of {force:g} N, but no FMU input is mapped to external_force_N")
        s = self._slave
        # a co-simulation FMU's own tolerance is the mapped parameter's business, as before
        self._call("fmi2SetupExperiment", s.setupExperiment,
                   tolerance if self.is_model_exchange else None, 0.0)
        self._call("fmi2EnterInitializationMode", s.enterInitializationMode)
        self.set_inputs(0.0, force)
        self._call("fmi2ExitInitializationMode", s.exitInitializationMode)
        self._t = 0.0
        if self.is_model_exchange:
            rtol = DEFAULT_ME_RTOL if tolerance is None else float(tolerance)
            self._me = ModelExchangeStepper(s, self.model_description, rtol, self.solver)
            self._call("the event iteration after initialisation", self._me.start, 0.0)

    def _write_inputs(self, vals: tuple[float, float]) -> bool:
        """Put ``vals`` (SI) into the input buffer; whether any FMU value changed."""
        changed = False
        for i, scale in enumerate(self._in_scale):
            x = scale * vals[i]
            changed |= x != self._in_val[i]
            self._in_val[i] = x
        return changed

    def _send_inputs(self) -> None:
        self._call("fmi2SetReal of the inputs", self._slave.fmi2SetReal, self._slave.component,
                   self._in_vr, len(self._in_scale), self._in_val)

    def set_inputs(self, command_V: float, external_force_N: float = 0.0) -> None:
        """Hold the command ``command_V`` [V] and the external force ``external_force_N`` [N]
        from now on."""
        self._write_inputs((command_V, external_force_N))
        self._send_inputs()

    def outputs(self) -> tuple[float, float, float, float]:
        """(stroke [m], stroke rate [m/s], pressure 1 [Pa], pressure 2 [Pa]); NaN for an
        output the map does not carry."""
        self._call("fmi2GetReal of the outputs", self._slave.fmi2GetReal, self._slave.component,
                   self._out_vr, len(self._out_map), self._out_val)
        out = [math.nan] * 4
        for j, (i, scale, offset) in enumerate(self._out_map):
            out[i] = scale * self._out_val[j] + offset
        return tuple(out)

    def step(self, command_V: float, dt: float, external_force_N: float = 0.0) -> str | None:
        """Advance one sample of ``dt`` [s] with ``command_V`` [V] and ``external_force_N``
        [N] held; None, or why the FMU failed (the run stops there, as when the built-in
        plant's integrator gives up)."""
        try:
            if self._me is None:
                self.set_inputs(command_V, external_force_N)
                self._slave.fmi2DoStep(self._slave.component, self._t, dt, 1)
            else:
                changed = self._write_inputs((command_V, external_force_N))
                if changed and self._in_discrete:     # discrete inputs change at an event only
                    self._me.at_event(self._t, self._send_inputs)
                elif changed:
                    self._send_inputs()
                self._me.advance(self._t, dt, changed)
        except FmuPlantError as exc:
            return str(exc)
        except Exception as exc:
            what = "the model-exchange integration" if self._me is not None else "fmi2DoStep"
            return f"{self.path.name}: {what} failed at t = {self._t:.6g} s ({_first_line(exc)})"
        self._t += dt
        return None

    def terminate(self) -> None:
        """End the run (the instance stays loaded for the next :meth:`instantiate`)."""
        self._me = None                # frees the integrator before the instance it calls
        if self._slave is not None and not self._fresh:
            try:
                self._slave.terminate()
            except Exception:         # a failed instance cannot terminate; reset recovers it
                pass

    def close(self) -> None:
        """Free the instance and remove the unzipped FMU."""
        self._me = None
        if self._slave is not None:
            try:
                self._slave.freeInstance()
            except Exception:
                pass
            self._slave = None
        self._cleanup_dir()
        self._fresh = True

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
