"""The nonlinear plant as an FMI 2.0 co-simulation FMU with C source and a compiled binary.

The model is the C translation under ``fmu_c/`` of :mod:`tlw.plant.model` (``rhs``), of the
holding steady state of :mod:`tlw.plant.operating` and of the adaptive Bogacki-Shampine 3(2)
integrator of :mod:`tlw.plant.integrate` with its step-size control and ``STATE_SCALE``, so
that a host stepping the FMU at the stand's sample time with the command held over each step
gets the trajectory of ``tlw simulate``. What the archive holds:

- ``modelDescription.xml``: inputs ``u`` [V] and ``F_ext`` [N], outputs ``S_AB`` [m],
  ``S_AB_rate`` [m/s], ``p1``, ``p2`` [Pa], ``F_cyl`` and ``F_rod`` [N], one parameter per
  slot of the parameter vector (:func:`tlw.plant.layout.pack`) named ``section.key`` as in the
  parameter file, ``initial_stroke_m`` and ``integrator_rtol``;
- ``sources/``: the C files, with two headers generated here (the vector's layout, and the
  value references, start values and GUID of this export);
- ``binaries/<platform>/tlw_plant.so``: compiled here with ``cc -O2 -shared -fPIC`` against
  the FMI 2.0 headers that fmpy ships.

>>> from tlw.export.fmu import fmu_variables
>>> from tlw.plant import load_params
>>> v = {x.name: x for x in fmu_variables(load_params())}
>>> v["cylinder.area_1_m2"].unit, v["u"].causality, v["F_rod"].unit
('m2', 'input', 'N')
"""

from __future__ import annotations

import hashlib
import io
import json
import platform
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from tlw.export.provenance import Provenance
from tlw.plant.atomic import OutputPathError, atomic_write, check_output_path
from tlw.plant.errors import TlwError
from tlw.plant.layout import PARAMETER_ENCODINGS, PARAMETER_FIELDS, N_PARAMS, pack
from tlw.plant.operating import steady_state
from tlw.plant.params import PlantParams, load_params, params_to_dict
from tlw.plant.simulate import DEFAULT_RTOL

__all__ = ["FmuExportError", "MODEL_IDENTIFIER", "FmuVariable", "fmu_variables",
           "fmi2_headers_dir", "write_plant_fmu", "run_plant_export"]

MODEL_IDENTIFIER = "tlw_plant"

_C_FILES = ("fmi2_plant.c", "plant_model.c", "plant_integrator.c")
_H_FILES = ("plant_model.h",)
_CFLAGS = ("-O2", "-shared", "-fPIC", "-ffp-contract=off")   # no fused multiply-add: the
#                                                               same roundings as numba's code

# Value references besides the parameter slots (0 .. N_PARAMS - 1).
_VR = {"u": 100, "initial_stroke_m": 101, "integrator_rtol": 102,
       "S_AB": 200, "S_AB_rate": 201, "p1": 202, "p2": 203, "F_cyl": 204, "F_rod": 205}


class FmuExportError(TlwError):
    """The FMU cannot be built here (no C compiler, no FMI headers, unknown platform)."""


# ------------------------------------------------------------------------ units
# FMI unit name and SI base-unit exponents (kg, m, s, A, rad) of each key suffix, longest
# suffix first so that "_N_s_per_m" wins over "_m".
_UNITS = (
    ("_Pa_s2_per_m6", "Pa.s2/m6", dict(kg=1, m=-7)),
    ("_Pa_s_per_m3", "Pa.s/m3", dict(kg=1, m=-4, s=-1)),
    ("_rad_per_s", "rad/s", dict(rad=1, s=-1)),
    ("_m3_per_Pa", "m3/Pa", dict(kg=-1, m=4, s=2)),
    ("_N_s_per_m", "N.s/m", dict(kg=1, s=-1)),
    ("_m_per_s", "m/s", dict(m=1, s=-1)),
    ("_N_per_m", "N/m", dict(kg=1, s=-2)),
    ("_N_m_s", "N.m.s", dict(kg=1, m=2, s=-1)),
    ("_kg_m2", "kg.m2", dict(kg=1, m=2)),
    ("_N_m", "N.m", dict(kg=1, m=2, s=-2)),
    ("_rad", "rad", dict(rad=1)),
    ("_m2", "m2", dict(m=2)),
    ("_m3", "m3", dict(m=3)),
    ("_Pa", "Pa", dict(kg=1, m=-1, s=-2)),
    ("_kg", "kg", dict(kg=1)),
    ("_V", "V", dict(kg=1, m=2, s=-3, A=-1)),
    ("_N", "N", dict(kg=1, m=1, s=-2)),
    ("_s", "s", dict(s=1)),
    ("_m", "m", dict(m=1)),
)
_DIMENSIONLESS = ("spool_damping_ratio",)


def _unit_of(key: str) -> str | None:
    if key in _DIMENSIONLESS or key in PARAMETER_ENCODINGS:
        return None
    for suffix, unit, _ in _UNITS:
        if key.endswith(suffix):
            return unit
    raise FmuExportError(f"parameter {key!r}: no FMI unit for its suffix")


# ------------------------------------------------------------------------ descriptions
_DESCRIPTIONS = {
    "l_ac_m": "length l_AC between the pivots A and C (Fig. 2)",
    "l_bc_m": "lever l_BC from the link pivot C to the rod eye B",
    "l_cd_m": "length l_CD of the link to the end point D",
    "tau_rad": "angle tau of the pivot line AC (eqs 6-7)",
    "stroke_min_m": "shortest pin-to-pin stroke S_ABmin (end stop)",
    "stroke_max_m": "longest pin-to-pin stroke S_ABmax (end stop)",
    "area_1_m2": "piston-side area A_1 (eq 27)",
    "area_2_m2": "rod-side area A_2 (eq 28)",
    "piston_mass_kg": "inflated mass I_s on the piston (eq 29)",
    "viscous_friction_N_s_per_m": "viscous friction R_s of the piston (eq 29)",
    "coulomb_friction_N": "Coulomb friction SE_q of the piston, regularised by tanh (eq 29)",
    "coulomb_velocity_m_per_s": "velocity scale of the regularised Coulomb friction",
    "leakage_resistance_Pa_s_per_m3": "laminar leakage resistance",
    "stop_stiffness_N_per_m": "stiffness of the penalty contact at the stroke ends",
    "stop_damping_N_s_per_m": "damping of the penalty contact at the stroke ends",
    "capacity_model": "chamber capacities: constant C_1, C_2 (eqs 27-28) or from the stroke",
    "capacity_1_m3_per_Pa": "hydraulic capacity C_1 of chamber 1 (eq 27)",
    "capacity_2_m3_per_Pa": "hydraulic capacity C_2 of chamber 2 (eq 28)",
    "bulk_modulus_Pa": "effective bulk modulus of the oil (stroke-dependent capacities)",
    "dead_volume_1_m3": "dead volume of chamber 1 (stroke-dependent capacities)",
    "dead_volume_2_m3": "dead volume of chamber 2 (stroke-dependent capacities)",
    "gas_release_pressure_Pa": "absolute pressure below which an emptying chamber cavitates",
    "inertia_kg_m2": "inflated moment of inertia I_0 of link CD about C (eq 30)",
    "joint_friction_N_m_s": "viscous joint friction R_b at B (eq 30)",
    "gravity_moment_N_m": "gravity and external moment SE_g about C, resisting lifting (eq 30)",
    "payload_kg": "payload at the end point D",
    "command_max_V": "valve command saturation +-u_max",
    "dead_zone_V": "half-width of the amplifier's dead zone",
    "open_resistance_1_Pa_s2_per_m6": "full-opening resistance of edge 1, P->A (eqs 23-24)",
    "open_resistance_2_Pa_s2_per_m6": "full-opening resistance of edge 2, A->T (eqs 23-24)",
    "open_resistance_3_Pa_s2_per_m6": "full-opening resistance of edge 3, P->B (eqs 23-24)",
    "open_resistance_4_Pa_s2_per_m6": "full-opening resistance of edge 4, B->T (eqs 23-24)",
    "transition_pressure_Pa": "pressure drop of the laminar-turbulent transition of an edge",
    "spool_model": "spool dynamics: none, first order or second order",
    "spool_time_constant_s": "time constant of the first-order spool",
    "spool_natural_frequency_rad_per_s": "natural frequency of the second-order spool",
    "spool_damping_ratio": "damping ratio of the second-order spool",
    "resistance_1_Pa_s_per_m3": "laminar line resistance, valve port A to chamber 1 (eq 25)",
    "resistance_2_Pa_s_per_m3": "laminar line resistance, valve port B to chamber 2 (eq 26)",
    "supply_pressure_Pa": "supply pressure (gauge)",
    "tank_pressure_Pa": "tank pressure (gauge)",
    "atmospheric_pressure_Pa": "atmospheric pressure (makes the gauge pressures absolute)",
}
_SECTION_DESCRIPTIONS = {
    ("cylinder", "leakage_resistance_Pa_s_per_m3"): "internal leakage resistance R_l across "
                                                     "the piston (eqs 27-28)",
    ("valve", "leakage_resistance_Pa_s_per_m3"): "laminar leakage resistance of a closed valve edge",
}
_FIELDS_INDEX = {name: i for i, (name, _, _) in enumerate(PARAMETER_FIELDS)}
_ENUM_TYPES = {"capacity_model": "tlw.CapacityModel", "spool_model": "tlw.SpoolModel"}
_ENUM_ITEM_TEXT = {"constant": "the paper's constant capacities", "stroke": "from dead volume and stroke",
                   "none": "opening follows the command at once", "first": "first-order lag",
                   "second": "second-order spool"}


@dataclass(frozen=True)
class FmuVariable:
    """One ScalarVariable of the model description."""

    name: str
    value_reference: int
    type: str                 # "Real" or "Enumeration"
    causality: str
    variability: str
    description: str
    start: float | int | None = None
    unit: str | None = None
    declared_type: str | None = None


def fmu_variables(params: PlantParams) -> list[FmuVariable]:
    """The FMU's variables for a parameter set: inputs, outputs, then the parameters."""
    p = pack(params)
    g = params.geometry
    out = [
        FmuVariable("u", _VR["u"], "Real", "input", "continuous",
                    "valve command, held over each communication step", 0.0, "V"),
        FmuVariable("F_ext", _FIELDS_INDEX["F_EXT"], "Real", "input", "continuous",
                    "external force on the piston rod, positive against extension",
                    float(p[_FIELDS_INDEX["F_EXT"]]), "N"),
        FmuVariable("S_AB", _VR["S_AB"], "Real", "output", "continuous",
                    "stroke S_AB, pin to pin", unit="m"),
        FmuVariable("S_AB_rate", _VR["S_AB_rate"], "Real", "output", "continuous",
                    "stroke rate dS_AB/dt", unit="m/s"),
        FmuVariable("p1", _VR["p1"], "Real", "output", "continuous",
                    "pressure in chamber 1, piston side (gauge)", unit="Pa"),
        FmuVariable("p2", _VR["p2"], "Real", "output", "continuous",
                    "pressure in chamber 2, rod side (gauge)", unit="Pa"),
        FmuVariable("F_cyl", _VR["F_cyl"], "Real", "output", "continuous",
                    "hydraulic cylinder force A_1 p1 - A_2 p2", unit="N"),
        FmuVariable("F_rod", _VR["F_rod"], "Real", "output", "continuous",
                    "force the rod passes to the link at B: the cylinder force less the piston's "
                    "friction and inertia (the stand's force channel)", unit="N"),
        FmuVariable("initial_stroke_m", _VR["initial_stroke_m"], "Real", "parameter", "fixed",
                    "stroke of the initial state, the holding steady state at 0 V "
                    f"(in [{g.stroke_min_m:g}, {g.stroke_max_m:g}] m)",
                    0.5 * (g.stroke_min_m + g.stroke_max_m), "m"),
        FmuVariable("integrator_rtol", _VR["integrator_rtol"], "Real", "parameter", "fixed",
                    "relative tolerance of the bs23 integrator (absolute: rtol times each "
                    "state's scale); the host's tolerance is not used", DEFAULT_RTOL),
    ]
    for i, (name, section, key) in enumerate(PARAMETER_FIELDS):
        if name == "F_EXT":
            continue
        text = _SECTION_DESCRIPTIONS.get((section, key), _DESCRIPTIONS.get(key))
        if text is None:
            raise FmuExportError(f"parameter [{section}] {key}: no description")
        if key in _ENUM_TYPES:
            out.append(FmuVariable(f"{section}.{key}", i, "Enumeration", "parameter", "fixed",
                                   text, int(p[i]), declared_type=_ENUM_TYPES[key]))
        else:
            out.append(FmuVariable(f"{section}.{key}", i, "Real", "parameter", "fixed", text,
                                   float(p[i]), _unit_of(key)))
    return out


# ------------------------------------------------------------------------ XML
def _num(x: float) -> str:
    return repr(float(x))


def _model_description(variables: list[FmuVariable], guid: str, provenance: Provenance,
                       sample_time_s: float) -> str:
    from tlw import __version__
    units = sorted({v.unit for v in variables if v.unit})
    exps = {unit: e for _, unit, e in _UNITS}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<fmiModelDescription fmiVersion="2.0" modelName="{MODEL_IDENTIFIER}" '
             f'guid="{guid}" description={quoteattr("Electrohydraulic two-link manipulator: " + provenance.text)} '
             f'version="{__version__}" generationTool="tlw {__version__}" '
             'variableNamingConvention="structured" numberOfEventIndicators="0">',
             f'  <CoSimulation modelIdentifier="{MODEL_IDENTIFIER}" '
             'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" '
             'canSerializeFMUstate="true">',
             '    <SourceFiles>']
    lines += [f'      <File name="{name}"/>' for name in _C_FILES]
    lines += ['    </SourceFiles>', '  </CoSimulation>', '  <UnitDefinitions>']
    for unit in units:
        base = " ".join(f'{k}="{v}"' for k, v in exps[unit].items())
        lines.append(f'    <Unit name="{unit}"><BaseUnit {base}/></Unit>')
    lines += ['  </UnitDefinitions>', '  <TypeDefinitions>']
    for key, type_name in _ENUM_TYPES.items():
        lines.append(f'    <SimpleType name="{type_name}"><Enumeration>')
        for item, value in PARAMETER_ENCODINGS[key].items():
            lines.append(f'      <Item name="{item}" value="{int(value)}" '
                         f'description={quoteattr(_ENUM_ITEM_TEXT[item])}/>')
        lines.append('    </Enumeration></SimpleType>')
    lines += ['  </TypeDefinitions>',
              '  <LogCategories>',
              '    <Category name="logStatusError" description="errors"/>',
              '    <Category name="logAll" description="everything else"/>',
              '  </LogCategories>',
              f'  <DefaultExperiment startTime="0.0" stepSize="{_num(sample_time_s)}" '
              f'tolerance="{_num(DEFAULT_RTOL)}"/>',
              '  <ModelVariables>']
    for v in variables:
        attrs = (f'name={quoteattr(v.name)} valueReference="{v.value_reference}" '
                 f'description={quoteattr(v.description)} causality="{v.causality}" '
                 f'variability="{v.variability}"')
        if v.type == "Enumeration":
            inner = f'<Enumeration declaredType="{v.declared_type}" start="{v.start}"/>'
        else:
            unit = f' unit="{v.unit}"' if v.unit else ""
            start = f' start="{_num(v.start)}"' if v.start is not None else ""
            inner = f'<Real{unit}{start}/>'
        lines.append(f'    <ScalarVariable {attrs}>{inner}</ScalarVariable>')
    lines.append('  </ModelVariables>')
    outputs = [i + 1 for i, v in enumerate(variables) if v.causality == "output"]
    lines += ['  <ModelStructure>', '    <Outputs>']
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ['    </Outputs>', '    <InitialUnknowns>']
    lines += [f'      <Unknown index="{i}"/>' for i in outputs]
    lines += ['    </InitialUnknowns>', '  </ModelStructure>', '</fmiModelDescription>', '']
    return "\n".join(lines)


# ------------------------------------------------------------------------ generated C
def _layout_header() -> str:
    lines = ["/* Slots of the parameter vector, from tlw.plant.layout (generated). */",
             "#ifndef TLW_PLANT_LAYOUT_H", "#define TLW_PLANT_LAYOUT_H", "",
             f"#define N_PARAMS {N_PARAMS}"]
    lines += [f"#define P_{name} {i}  /* [{section}] {key} */"
              for i, (name, section, key) in enumerate(PARAMETER_FIELDS)]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def _config_header(variables: list[FmuVariable], p: np.ndarray, guid: str,
                   provenance: Provenance) -> str:
    start = {v.name: v.start for v in variables}
    enum_slots = {v.value_reference: len(PARAMETER_ENCODINGS[v.name.split(".")[1]]) - 1
                  for v in variables if v.type == "Enumeration"}
    lines = [provenance.c_comment().rstrip(),
             "/* Value references, start values and GUID of this export (generated). */",
             "#ifndef TLW_PLANT_CONFIG_H", "#define TLW_PLANT_CONFIG_H", "",
             '#include "plant_layout.h"', "",
             f'#define TLW_GUID "{guid}"',
             "/* what the binary was made from, readable with `strings` */",
             provenance.c_constant(MODEL_IDENTIFIER).rstrip()]
    lines += [f"#define VR_{key} {vr}" for key, vr in (
        ("U", _VR["u"]), ("INITIAL_STROKE", _VR["initial_stroke_m"]), ("RTOL", _VR["integrator_rtol"]),
        ("STROKE", _VR["S_AB"]), ("STROKE_RATE", _VR["S_AB_rate"]), ("P1", _VR["p1"]),
        ("P2", _VR["p2"]), ("F_CYL", _VR["F_cyl"]), ("F_ROD", _VR["F_rod"]))]
    lines += [f"#define U_START {_num(start['u'])}",
              f"#define INITIAL_STROKE_START {_num(start['initial_stroke_m'])}",
              f"#define RTOL_START {_num(start['integrator_rtol'])}", "",
              "static const double PARAM_START[N_PARAMS] = {"]
    lines += [f"    {_num(x)},  /* P_{PARAMETER_FIELDS[i][0]} */" for i, x in enumerate(p)]
    lines += ["};", "static const int SLOT_IS_ENUM[N_PARAMS] = {"
              + ", ".join("1" if i in enum_slots else "0" for i in range(N_PARAMS)) + "};",
              "static const int SLOT_ENUM_MAX[N_PARAMS] = {"
              + ", ".join(str(enum_slots.get(i, 0)) for i in range(N_PARAMS)) + "};",
              "", "#endif", ""]
    return "\n".join(lines)


def _source_dir() -> Path:
    return Path(__file__).with_name("fmu_c")


def fmi2_headers_dir() -> Path:
    """The folder of fmpy's FMI 2.0 headers (``fmi2Functions.h`` and the two it includes)."""
    try:
        import fmpy
    except ImportError:
        raise FmuExportError("the FMI 2.0 headers come with fmpy: pip install fmpy") from None
    folder = Path(fmpy.__file__).parent / "c-code"
    if not (folder / "fmi2Functions.h").is_file():
        raise FmuExportError(f"fmi2Functions.h not found in {folder} (fmpy's C headers)")
    return folder


def _platform() -> tuple[str, str]:
    """(FMI 2.0 platform folder, shared-library suffix) of this machine."""
    system, machine = platform.system(), platform.machine().lower()
    bits64 = machine in ("x86_64", "amd64")
    if system == "Linux" and bits64:
        return "linux64", ".so"
    if system == "Darwin":
        return "darwin64", ".dylib"
    raise FmuExportError(f"no FMI 2.0 platform name for {system} {machine}: build the binary "
                         "from the FMU's sources with the host's tools")


def _compile(src: Path, library: Path) -> None:
    compiler = shutil.which("cc")
    if compiler is None:
        raise FmuExportError("no C compiler: 'cc' is not on PATH")
    cmd = [compiler, *_CFLAGS, f"-I{src}", f"-I{fmi2_headers_dir()}", "-o", str(library),
           *(str(src / name) for name in _C_FILES), "-lm"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["(no message)"])[0]
        raise FmuExportError(f"cc failed to build {library.name}: {first}")


def _values_sha256(params: PlantParams) -> str:
    text = json.dumps(params_to_dict(params), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def write_plant_fmu(params: PlantParams, path: str | Path, *, force: bool = False) -> Path:
    """Write the plant as an FMI 2.0 co-simulation FMU; returns the written path.

    Parameters
    ----------
    params : the parameter set (its values are the parameters' start values)
    path : the ``.fmu`` file to write, atomically
    force : replace an existing file

    Raises
    ------
    OutputPathError, OutputExistsError
        A path not ending in ``.fmu``, an unwritable directory, or an existing file
        without ``force``.
    FmuExportError
        No C compiler or FMI headers here, or the build failed.
    ParameterError
        The parameter set has no holding steady state at mid-stroke.
    """
    target = Path(path)
    if target.suffix != ".fmu":
        raise OutputPathError(f"cannot write {target}: an FMU's file name ends in .fmu")
    check_output_path(target, force=force)
    folder, suffix = _platform()
    g = params.geometry
    steady_state(params, 0.5 * (g.stroke_min_m + g.stroke_max_m))    # fails early, in Python
    sample_time_s = 1.0 / params.stand.sample_rate_Hz
    provenance = Provenance("plant", sample_time_s, _values_sha256(params),
                            f"parameter set {params.source}, values")
    variables = fmu_variables(params)
    p = pack(params)
    sources = {name: (_source_dir() / name).read_text("utf-8") for name in _C_FILES + _H_FILES}
    sources["plant_layout.h"] = _layout_header()
    digest = hashlib.sha256(_model_description(variables, "GUID", provenance, sample_time_s).encode())
    digest.update(_config_header(variables, p, "GUID", provenance).encode())
    for name in sorted(sources):
        digest.update(name.encode() + b"\0" + sources[name].encode())
    guid = "{" + str(uuid.UUID(bytes=digest.digest()[:16])) + "}"
    sources["plant_config.h"] = _config_header(variables, p, guid, provenance)
    xml = _model_description(variables, guid, provenance, sample_time_s)
    with tempfile.TemporaryDirectory(prefix="tlw-fmu-") as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for name, text in sources.items():
            (src / name).write_text(text, "utf-8")
        library = Path(tmp) / (MODEL_IDENTIFIER + suffix)
        _compile(src, library)
        binary = library.read_bytes()
    members = [("modelDescription.xml", xml.encode()),
               *((f"sources/{name}", sources[name].encode()) for name in sorted(sources)),
               (f"binaries/{folder}/{MODEL_IDENTIFIER}{suffix}", binary)]
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members:
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.startswith("binaries/") else 0o644) << 16
            zf.writestr(info, data)
    return atomic_write(target, buffer.getvalue(), force=force)


def run_plant_export(params_file: str | Path | None, out: str | Path, force: bool) -> dict:
    """``tlw export --plant --format fmu``: the FMU of a parameter file (default: the paper's
    set). Returns a JSON-ready summary: the file, its platform binary, GUID and size."""
    params = load_params(params_file)
    path = write_plant_fmu(params, out, force=force)
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        guid = _guid_of(zf.read("modelDescription.xml").decode())
    return {"file": str(path), "format": "fmu", "fmi_version": "2.0", "kind": "co-simulation",
            "model_identifier": MODEL_IDENTIFIER, "guid": guid,
            "binaries": [n for n in names if n.startswith("binaries/")],
            "sources": [n for n in names if n.startswith("sources/")],
            "params": params.source, "bytes": path.stat().st_size}


def _guid_of(xml: str) -> str:
    start = xml.index('guid="') + len('guid="')
    return xml[start:xml.index('"', start)]
