"""MATLAB interchange: an identified linear model as a MATLAB v5 ``.mat`` file.

A MATLAB user runs ``load model.mat`` and then the lines in ``howto`` to get ``ss``/``tf``
objects; nothing else of the workbench is needed. The variables (2-D doubles unless said):

==============  ==========================================================================
A, B, C, D      the state-space matrices of the model's own system (a transfer function
                is realised as python-control's ``ss`` does; a static gain has a 0x0 A)
Ts              sample time [s]; 0 for a continuous model
InputDelay      input delay [s] of a continuous model; 0 for a discrete one, whose delay is
                inside its matrices (e.g. ARX's nk). MATLAB counts a discrete system's
                InputDelay in samples: with 0 the two conventions agree.
InputName       cellstr (n_u x 1), the input signals with their units in the names
OutputName      cellstr (n_y x 1)
StateName       cellstr (n_x x 1): x1, x2, ... (an identified model's states have no
                physical meaning)
num, den        SISO only: numerator and denominator row vectors in descending powers of
                s or z (MATLAB's ``tf(num, den, Ts)`` convention)
K               discrete models with an innovations gain: x+ = A x + B u + K e (n_x x n_y)
NoiseVariance   the innovations' variance (n_y x 1), when estimated
InputOffset     the operating point the model's inputs are deviations from (n_u x 1), when
OutputOffset    the data were centred before the fit (n_y x 1)
tlw             struct: format ``'tlw-matlab'``, version (of this layout, 1), created_by,
                created_utc, kind ``'model'``, estimator (arx, oe, tf, ss, frf),
                source_model_sha256 (of the JSON model file it came from; '' if none),
                data_sha256 (cellstr: the estimation data files), data_sample_time_s
howto           char: the MATLAB lines that build the objects
==============  ==========================================================================

Files are written atomically (:func:`tlw.plant.atomic.atomic_write`), never over an existing
file without ``force``, and only with the ``.mat`` extension (:class:`MatFileError`).

>>> import control, tempfile, pathlib, scipy.io
>>> from tlw.identify.models import LinearModel
>>> m = LinearModel("oe", control.tf([0.1], [1, -0.9], 0.01), 0.01, ("command_V",), ("stroke_m",))
>>> path = write_model_mat(m, pathlib.Path(tempfile.mkdtemp()) / "m.mat")
>>> v = scipy.io.loadmat(path, simplify_cells=True)
>>> float(v["Ts"]), v["InputName"], v["den"].tolist(), v["tlw"]["kind"]
(0.01, 'command_V', [1.0, -0.9], 'model')
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import os
import re
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Mapping, Sequence

import control
import numpy as np
import scipy.io

from tlw.plant.atomic import atomic_write, check_output_path
from tlw.plant.errors import TlwError

from .experiment import Experiment
from .models import LinearModel

__all__ = ["MAT_FORMAT", "MAT_VERSION", "MatFileError", "check_mat_path", "file_sha256",
           "system_variables", "header", "model_mat_variables", "mat_bytes", "write_mat",
           "write_model_mat", "write_identification_mat"]

MAT_FORMAT = "tlw-matlab"
MAT_VERSION = 1

_DEFAULT_STATE = re.compile(r"^x\[\d+\]$")


class MatFileError(TlwError, ValueError):
    """A MATLAB export that cannot be made: wrong file extension, or nothing to export."""


def check_mat_path(path: str | os.PathLike[str], *, force: bool = False) -> Path:
    """``path`` if it ends in ``.mat`` and may be written (no existing file without ``force``)."""
    p = Path(path)
    if p.suffix.lower() != ".mat":
        raise MatFileError(f"{p}: expected a .mat file name for the MATLAB export, got "
                           f"{p.suffix or 'no extension'!r}")
    return check_output_path(p, force=force)


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of the bytes of the file ``path``."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _version() -> str:
    try:
        return version("tlw-workbench")
    except PackageNotFoundError:
        return "unknown"


def _double(a) -> np.ndarray:
    """A 2-D float array (MATLAB double), shape kept for 2-D input."""
    arr = np.asarray(a, dtype=float)
    return arr.reshape(1, -1) if arr.ndim < 2 else arr


def _column(values) -> np.ndarray:
    return np.asarray(values, dtype=float).reshape(-1, 1)


def _cellstr(names: Sequence[str]) -> np.ndarray:
    """A MATLAB cellstr column (savemat writes an object array of str as a cell array)."""
    out = np.empty((len(names), 1), dtype=object)
    for i, name in enumerate(names):
        out[i, 0] = str(name)
    return out


def _state_names(sys: control.StateSpace) -> list[str]:
    labels = list(getattr(sys, "state_labels", []) or [])
    if len(labels) != sys.nstates or all(_DEFAULT_STATE.match(s) for s in labels):
        return [f"x{i + 1}" for i in range(sys.nstates)]
    return labels


def system_variables(sys, *, input_names: Sequence[str], output_names: Sequence[str],
                     input_delay_s: float = 0.0) -> dict:
    """A, B, C, D, Ts, InputDelay, InputName, OutputName, StateName of ``sys``, a python-control
    system (and num, den when it is SISO): the variables MATLAB's ``ss``/``tf`` take.
    ``input_names`` and ``output_names`` name its signals; ``input_delay_s`` [s] is the input
    delay of a continuous system."""
    ss = control.ss(sys)
    continuous = ss.dt is None or ss.dt == 0
    if len(input_names) != ss.ninputs or len(output_names) != ss.noutputs:
        raise MatFileError(f"names: expected {ss.ninputs} input and {ss.noutputs} output name(s), "
                           f"got {len(input_names)} and {len(output_names)}")
    if not continuous and input_delay_s:
        raise MatFileError("input_delay_s: a discrete system's delay belongs in its matrices")
    states = _state_names(ss)
    out = {"A": _double(ss.A).reshape(ss.nstates, ss.nstates),
           "B": _double(ss.B).reshape(ss.nstates, ss.ninputs),
           "C": _double(ss.C).reshape(ss.noutputs, ss.nstates),
           "D": _double(ss.D).reshape(ss.noutputs, ss.ninputs),
           "Ts": 0.0 if continuous else float(ss.dt), "InputDelay": float(input_delay_s),
           "InputName": _cellstr(input_names), "OutputName": _cellstr(output_names),
           "StateName": _cellstr(states)}
    if ss.issiso():
        tf = sys if isinstance(sys, control.TransferFunction) else control.tf(ss)
        out["num"] = _double(np.asarray(tf.num[0][0], float))
        out["den"] = _double(np.asarray(tf.den[0][0], float))
    return out


def header(kind: str, *, source_model_sha256: str | None = None,
           data_sha256: Sequence[str | None] = (), **fields: Any) -> dict:
    """The ``tlw`` struct: what wrote the file, when, from what: the file's ``kind``, the
    SHA-256 of the model file (``source_model_sha256``) and of the data files
    (``data_sha256``) it came from, and further ``fields``."""
    return {"format": MAT_FORMAT, "version": float(MAT_VERSION), "created_by": f"tlw {_version()}",
            "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
            "kind": kind, "source_model_sha256": source_model_sha256 or "",
            "data_sha256": _cellstr([s or "" for s in data_sha256]), **fields}


def _model_howto(file_name: str, v: Mapping[str, Any]) -> str:
    lines = [f"load('{file_name}')   % units are in the signal names",
             "sys = ss(A, B, C, D, Ts, 'InputDelay', InputDelay, 'InputName', InputName, "
             "'OutputName', OutputName, 'StateName', StateName);"]
    if "num" in v:
        lines.append("G = tf(num, den, Ts, 'InputDelay', InputDelay, 'InputName', InputName, "
                     "'OutputName', OutputName);   % the same model as a transfer function")
    if "K" in v:
        lines.append("m = idss(A, B, C, D, K, zeros(size(A, 1), 1), Ts);   % with the innovations "
                     "gain (System Identification Toolbox)")
    if "InputOffset" in v:
        lines.append("% the model maps u - InputOffset to y - OutputOffset (the data were centred)")
    if v["Ts"] == 0 and v["InputDelay"] > 0:
        lines.append("% continuous model: InputDelay is in seconds")
    return "\n".join(lines)


def model_mat_variables(model: LinearModel, *, file_name: str = "model.mat",
                        source_model_sha256: str | None = None,
                        experiments: Sequence[Experiment] | None = None) -> dict:
    """The MATLAB variables of a linear model (module docstring); ``file_name`` goes into
    ``howto``, ``source_model_sha256`` into the header, and the ``experiments`` it was fitted
    on are recorded. A grey-box model has no linear system to export: MatFileError."""
    if not isinstance(model, LinearModel):
        raise MatFileError(f"model: expected a linear model (arx, oe, tf, ss, frf) for the MATLAB "
                           f"export, got {getattr(model, 'kind', type(model).__name__)!r}; a grey-box "
                           f"model is written as JSON only")
    v = system_variables(model.sys, input_names=model.input_names, output_names=model.output_names,
                         input_delay_s=model.input_delay_s)
    n_x = v["A"].shape[0]
    if not model.is_continuous and model.K is not None and model.K.shape == (n_x, len(model.output_names)):
        v["K"] = _double(model.K).reshape(model.K.shape)
    if model.noise_variance is not None:
        v["NoiseVariance"] = _column(model.noise_variance)
    offsets_u, offsets_y = model.settings.get("input_offsets"), model.settings.get("output_offsets")
    if offsets_u is not None and offsets_y is not None:
        v["InputOffset"], v["OutputOffset"] = _column(offsets_u), _column(offsets_y)
    v["tlw"] = header("model", source_model_sha256=source_model_sha256,
                      data_sha256=[e.source_sha256 for e in (experiments or ())],
                      estimator=model.kind, data_sample_time_s=float(model.dt_s))
    v["howto"] = _model_howto(file_name, v)
    return v


def mat_bytes(variables: Mapping[str, Any]) -> bytes:
    """The MATLAB v5 file (compressed, 1-D arrays as columns) of ``variables``."""
    buf = io.BytesIO()
    scipy.io.savemat(buf, dict(variables), do_compression=True, oned_as="column",
                     long_field_names=True)       # struct fields up to 63 characters, as MATLAB
    return buf.getvalue()


def write_mat(path: str | os.PathLike[str], variables: Mapping[str, Any], *,
              force: bool = False) -> Path:
    """Write ``variables`` as the .mat file ``path`` atomically (refuses another extension, and an
    existing file without ``force``)."""
    target = check_mat_path(path, force=force)
    return atomic_write(target, mat_bytes(variables), force=force)


def write_model_mat(model: LinearModel, path: str | os.PathLike[str], force: bool = False, *,
                    model_file: str | os.PathLike[str] | None = None,
                    experiments: Sequence[Experiment] | None = None) -> Path:
    """Write a linear model as the .mat file ``path`` (module docstring), replacing an
    existing file only with ``force``. ``model_file``: the JSON model file it was read from
    (its SHA-256 goes into ``tlw.source_model_sha256``); ``experiments``: the data it was
    fitted on."""
    target = check_mat_path(path, force=force)
    sha = None if model_file is None else file_sha256(model_file)
    variables = model_mat_variables(model, file_name=target.name, source_model_sha256=sha,
                                    experiments=experiments)
    return write_mat(target, variables, force=force)


def write_identification_mat(report, out: str | os.PathLike[str], *, force: bool = False) -> list[str]:
    """``tlw identify --out NAME.mat``: the model as a .mat file and, beside it, the comparison
    and residual plots that :func:`tlw.identify.workflow.write_identification` writes for a
    JSON model file, from the :class:`~tlw.identify.workflow.IdentificationReport` ``report``;
    existing files are replaced only with ``force``. Returns the written paths."""
    from tlw.plant.atomic import atomic_write_group

    from .workflow import validation_plots
    out = check_mat_path(out, force=force)
    variables = model_mat_variables(report.model, file_name=out.name, experiments=report.estimation)
    plots = validation_plots(report, out)
    for path in plots:
        check_output_path(path, force=force)
    write_mat(out, variables, force=force)
    atomic_write_group(plots, force=force)
    return [str(out), *map(str, plots)]
