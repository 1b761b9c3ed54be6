"""Model files: what the identification layer writes and the design layer reads.

A model file is JSON, never a pickle (opening one cannot run code): versioned, with the
estimator's settings, the hashes of the data files it was fitted on, the estimates and their
covariance, and the validation figures. Two kinds of content:

- a linear model (``kind`` arx, oe, tf, ss, frf): the system as a transfer function or state
  space (discrete with its sample time, or continuous), the innovations gain, the parameters;
- a grey-box model (``kind`` greybox): the whole physical parameter set of the plant with the
  estimated entries, their standard errors and correlation.

>>> import control, tempfile, pathlib
>>> from tlw.identify.models import LinearModel
>>> m = LinearModel("oe", control.tf([0.1], [1, -0.9], 0.01), 0.01, ("command_V",), ("stroke_m",))
>>> path = pathlib.Path(tempfile.mkdtemp()) / "m.json"
>>> _ = save_model(path, m)
>>> back = load_model(path)
>>> back.kind, back.sys.dt, [float(c) for c in back.sys.den[0][0]]
('oe', 0.01, [1.0, -0.9])
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Mapping, Sequence

import control
import numpy as np

from tlw.plant.jsonio import dumps
from tlw.plant.atomic import atomic_write
from tlw.plant.limits import first_non_finite, read_json
from tlw.plant.params import PlantParams, params_from_dict, params_to_dict

from .experiment import Experiment, IdentificationError
from .greybox_params import name_from_unit_key, unit_keyed
from .models import LinearModel
from tlw.plant.frozen_mapping import FrozenMapping

__all__ = ["FORMAT", "VERSION", "ModelFileError", "GreyBoxModel", "save_model", "load_model",
           "model_to_dict", "model_from_dict"]

FORMAT = "tlw-model"
VERSION = 1
LINEAR_KINDS = ("arx", "oe", "tf", "ss", "frf")
#: Largest system order a model file may hold (the design layer's matrices grow with its square).
MAX_SYSTEM_ORDER = 200


class ModelFileError(IdentificationError):
    """A model file that cannot be read: wrong format, version or kind, or malformed."""


@dataclass(frozen=True, eq=False)
class GreyBoxModel:
    """A grey-box estimate: the plant's parameter set with the estimated entries.

    Attributes
    ----------
    params : PlantParams
        The parameter set with the estimates in place.
    estimates, std_errors : mapping of str to float
        Estimate and standard error of each free parameter by short name [SI].
    correlation : (p, p) ndarray
        Correlation of the estimates, in the order of ``estimates``.
    settings : mapping
        Settings of the fit (free parameters, warnings, convergence, ...).
    """

    params: PlantParams
    estimates: Mapping[str, float]
    std_errors: Mapping[str, float]
    correlation: np.ndarray
    settings: Mapping[str, Any] = field(default_factory=dict)

    kind = "greybox"

    def __post_init__(self) -> None:
        corr = np.array(self.correlation, dtype=float)
        corr.flags.writeable = False
        object.__setattr__(self, "correlation", corr)
        for name in ("estimates", "std_errors", "settings"):
            object.__setattr__(self, name, FrozenMapping(dict(getattr(self, name))))


def _version() -> str:
    try:
        return version("tlw-workbench")
    except PackageNotFoundError:
        return "unknown"


def _array(a) -> list | None:
    return None if a is None else np.asarray(a, dtype=float).tolist()


def _system_to_dict(sys) -> dict:
    dt = None if sys.dt in (None, 0) else float(sys.dt)
    if isinstance(sys, control.TransferFunction):
        if sys.ninputs != 1 or sys.noutputs != 1:
            sys = control.ss(sys)
        else:
            return {"type": "tf", "num": np.asarray(sys.num[0][0], float).tolist(),
                    "den": np.asarray(sys.den[0][0], float).tolist(), "dt_s": dt}
    return {"type": "ss", "A": _array(sys.A), "B": _array(sys.B), "C": _array(sys.C),
            "D": _array(sys.D), "dt_s": dt}


def _finite_array(where: str, value, *, optional: bool = False) -> None:
    """Refuse NaN, infinities, non-numbers and empty arrays in a numeric entry, naming it."""
    if value is None and optional:
        return
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ModelFileError(f"{where}: expected numbers, got {_short(value)}") from None
    if a.size == 0:
        raise ModelFileError(f"{where}: expected numbers, got an empty list")
    if not np.all(np.isfinite(a)):
        raise ModelFileError(f"{where}: expected finite numbers, got {_short(value)}")


def _short(value, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."


def _system_from_dict(d: Mapping[str, Any]):
    if not isinstance(d, Mapping):
        raise ModelFileError(f"system: expected a table, got {_short(d)}")
    dt = d.get("dt_s", d.get("dt"))          # "dt": the key of files written before units
    if dt is not None:
        _finite_array("system.dt_s", dt)
        if float(dt) <= 0:
            raise ModelFileError(f"system.dt_s: expected a positive sample time [s] or null, got {dt!r}")
    dt = 0 if dt is None else float(dt)
    if d.get("type") == "tf":
        for key in ("num", "den"):
            _finite_array(f"system.{key}", d[key])
        num = np.trim_zeros(np.atleast_1d(np.asarray(d["num"], dtype=float)), "f")
        den = np.trim_zeros(np.atleast_1d(np.asarray(d["den"], dtype=float)), "f")
        if den.size == 0:
            raise ModelFileError("system.den: expected a non-zero denominator")
        if den.size - 1 > MAX_SYSTEM_ORDER:
            raise ModelFileError(f"system.den: order {den.size - 1} is more than the "
                                 f"{MAX_SYSTEM_ORDER} a model file may have")
        if num.size > den.size:
            raise ModelFileError(f"system: a transfer function of numerator degree {num.size - 1} "
                                 f"over denominator degree {den.size - 1} is not proper "
                                 f"(expected num no longer than den)")
        return control.tf(d["num"], d["den"], dt)
    if d.get("type") == "ss":
        for key in ("A", "B", "C", "D"):
            _finite_array(f"system.{key}", d[key])
        n = np.shape(np.asarray(d["A"], dtype=float))[0] if np.ndim(d["A"]) else 0
        if n > MAX_SYSTEM_ORDER:
            raise ModelFileError(f"system.A: order {n} is more than the {MAX_SYSTEM_ORDER} a "
                                 f"model file may have")
        return control.ss(d["A"], d["B"], d["C"], d["D"], dt)
    raise ModelFileError(f"system type: expected 'tf' or 'ss', got {d.get('type')!r}")


def _data_records(experiments: Sequence[Experiment] | None) -> list[dict]:
    return [{"name": e.name, "sha256": e.source_sha256, "samples": e.n_samples,
             "sample_rate_Hz": e.sample_rate_Hz} for e in (experiments or [])]


def _plain(value):
    """Mappings as dicts and tuples as lists, all the way down (read-only figures to JSON)."""
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def model_to_dict(model, *, experiments: Sequence[Experiment] | None = None,
                  figures: Mapping[str, Any] | None = None) -> dict:
    """The JSON-able content of the model file of ``model``, with the data records of
    ``experiments`` and the validation ``figures``."""
    head = {"format": FORMAT, "version": VERSION, "kind": model.kind,
            "created_by": f"tlw {_version()}",
            "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "data": _data_records(experiments), "figures": _plain(figures or {})}
    if isinstance(model, LinearModel):
        head.update({
            "settings": dict(model.settings), "dt_s": model.dt_s,
            "signals": {"inputs": list(model.input_names), "outputs": list(model.output_names)},
            "system": _system_to_dict(model.sys), "K": _array(model.K),
            "parameters": {"names": list(model.parameter_names), "values": _array(model.parameters),
                           "covariance": _array(model.covariance)},
            "noise_variance": _array(model.noise_variance)})
    elif isinstance(model, GreyBoxModel):
        head.update({"settings": dict(model.settings), "plant_parameters": params_to_dict(model.params),
                     # keyed with their units (extend_Pa_s2_per_m6); read back by name
                     "estimates": unit_keyed(model.estimates),
                     "std_errors": unit_keyed(model.std_errors),
                     "correlation": _array(model.correlation)})
    else:
        raise TypeError(f"model: expected a LinearModel or GreyBoxModel, got {type(model).__name__}")
    return head


def _by_name(where: str, table: Mapping[str, float]) -> dict[str, float]:
    try:
        return {name_from_unit_key(key): value for key, value in table.items()}
    except IdentificationError as exc:
        raise ModelFileError(f"{where}.{exc}") from None


def model_from_dict(d: Mapping[str, Any], source: str = "<dict>"):
    """A LinearModel or GreyBoxModel from ``d``, the content of a model file (validated;
    ``source`` names it in messages)."""
    if not isinstance(d, Mapping) or d.get("format") != FORMAT:
        raise ModelFileError(f"{source}: not a tlw model file (format {d.get('format') if isinstance(d, Mapping) else None!r})")
    if d.get("version") != VERSION:
        raise ModelFileError(f"{source}: model file version {d.get('version')!r}; this tlw reads version {VERSION}")
    kind = d.get("kind")
    try:
        if kind in LINEAR_KINDS:
            p = d.get("parameters") or {}
            _finite_array("dt_s", d["dt_s"])
            for where, value in (("K", d.get("K")), ("parameters.values", p.get("values")),
                                 ("parameters.covariance", p.get("covariance")),
                                 ("noise_variance", d.get("noise_variance"))):
                if value is not None and np.size(value) > 0:
                    _finite_array(where, value)
            return LinearModel(
                kind, _system_from_dict(d["system"]), float(d["dt_s"]),
                tuple(d["signals"]["inputs"]), tuple(d["signals"]["outputs"]),
                K=d.get("K"), parameters=p.get("values"), parameter_names=tuple(p.get("names") or ()),
                covariance=p.get("covariance"), noise_variance=d.get("noise_variance"),
                settings=d.get("settings") or {})
        if kind == "greybox":
            for key in ("estimates", "std_errors"):
                if not isinstance(d.get(key), Mapping):
                    raise ModelFileError(f"{key}: expected a table of numbers, got {_short(d.get(key))}")
                for name, value in d[key].items():
                    _finite_array(f"{key}.{name}", value)
            return GreyBoxModel(params_from_dict(d["plant_parameters"], source=source),
                                _by_name("estimates", d["estimates"]),
                                _by_name("std_errors", d["std_errors"]), d["correlation"],
                                d.get("settings") or {})
    except ModelFileError as exc:
        if str(exc).startswith(f"{source}:"):
            raise
        raise ModelFileError(f"{source}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, IdentificationError):
            raise
        raise ModelFileError(f"{source}: malformed {kind} model ({type(exc).__name__}: {exc})") from None
    raise ModelFileError(f"{source}: unknown model kind {kind!r}; expected one of {[*LINEAR_KINDS, 'greybox']}")


def _finite_json(obj):
    """Replace NaN/inf (not valid JSON) by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return _finite_json(obj.item())
    return obj


def save_model(path: str | Path, model, *, experiments: Sequence[Experiment] | None = None,
               figures: Mapping[str, Any] | None = None, force: bool = False) -> Path:
    """Write ``model`` as the model file ``path`` atomically (no overwrite without ``force``),
    with the data records of ``experiments`` and the ``figures`` of its validation."""
    content = _finite_json(model_to_dict(model, experiments=experiments, figures=figures))
    return atomic_write(path, dumps(content, indent=1) + "\n", force=force)


def load_model(path: str | Path):
    """Read the model file ``path``; raises :class:`ModelFileError` for anything but a valid one."""
    p = Path(path)
    if not p.exists() and not p.is_symlink():
        raise ModelFileError(f"{p}: model file not found")
    data = read_json(p, what="model file", error=ModelFileError, finite=False)
    bad = first_non_finite(data)
    if bad is not None:
        raise ModelFileError(f"{p}: {bad[0]}: expected a finite number, got {bad[1]} (NaN and "
                             f"Infinity are not JSON; a missing value is null)")
    return model_from_dict(data, source=str(p))
