"""``tlw export``: a catalogue controller, designed as ``tlw design`` designs it, written as
dependency-free C99 for the stand's real-time target (``<name>.h``, ``<name>.c``)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tlw.design.base import DesignError
from tlw.design.catalogue import CONTROLLER_NAMES, build_controller
from tlw.design.plant_model import design_model_from_file, design_model_from_plant
from tlw.design_job import MAX_SAMPLE_TIME_S, MIN_SAMPLE_TIME_S, gate_model
from tlw.export.c_controllers import PRECISIONS, write_controller_c
from tlw.export.provenance import Provenance, file_sha256
from tlw.plant.atomic import check_output_path
from tlw.plant.params import load_params

__all__ = ["run_export", "FORMATS"]

#: The formats ``tlw export`` writes.
FORMATS = ("c",)


def run_export(controller: str, *, model: str | None, params_file: str | None,
               sample_time_s: float | None, out: Path, precision: str = "double",
               force: bool = False, export_format: str = "c",
               accept_model_risk: bool = False) -> dict:
    """Design ``controller`` (the catalogue's factory, from the plant's linearisation or the
    model file, through the model gate as ``tlw design``) and write it as C into ``out``.

    Parameters
    ----------
    controller : str
        pi, pid, statefb, lqr, deadbeat, sequence or mpc.
    model : str or None
        Model file to design from; None: the plant's linearisation.
    params_file : str or None
        Parameter file (TOML) of the plant; None: the paper's set.
    sample_time_s : float or None
        Controller sample time [s]; None: the stand's.
    out : Path
        Output directory of ``<controller>.h`` and ``<controller>.c``.
    precision : {"double", "float"}
        Real type of the generated code.
    force : bool
        Overwrite existing files.
    export_format : {"c"}
        The output format.
    accept_model_risk : bool
        Export from a model the model gate refuses.

    Returns
    -------
    dict
        The summary: controller, design model, sample time [s], precision, provenance, files
        and ``text`` (what the command prints).
    """
    if controller not in CONTROLLER_NAMES:
        raise DesignError(f"--controller: expected one of {list(CONTROLLER_NAMES)}, got "
                          f"{controller!r}")
    if export_format not in FORMATS:
        raise DesignError(f"--format: expected one of {list(FORMATS)}, got {export_format!r}")
    if precision not in PRECISIONS:
        raise DesignError(f"--precision: expected one of {list(PRECISIONS)}, got {precision!r}")
    if sample_time_s is not None and not (
            np.isfinite(sample_time_s) and MIN_SAMPLE_TIME_S <= sample_time_s <= MAX_SAMPLE_TIME_S):
        raise DesignError(f"--sample-time: expected {MIN_SAMPLE_TIME_S:g} s to "
                          f"{MAX_SAMPLE_TIME_S:g} s, got {sample_time_s:g} s")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for suffix in (".h", ".c"):                     # before the design, which takes seconds
        check_output_path(out / f"{controller}{suffix}", force=force)
    t0 = time.perf_counter()
    params = load_params(params_file)
    warnings = gate_model(model, accept_model_risk) if model else []
    dm = (design_model_from_file(model, params, sample_time_s=sample_time_s) if model
          else design_model_from_plant(params, sample_time_s=sample_time_s))
    law = build_controller(controller, dm)
    source = dm.source.removeprefix("model ") if model else f"the plant's {dm.source}"
    provenance = Provenance(what=f"controller {controller}", sample_time_s=law.sample_time_s,
                            model_sha256=file_sha256(model), model_source=source)
    if controller == "mpc":
        from tlw.export.c_mpc import write_mpc_c      # the MPC's own exporter (its QP solver)
        files = write_mpc_c(law, out, name=controller, provenance=provenance,
                            precision=precision, force=force)
    else:
        files = write_controller_c(law, out, name=controller, provenance=provenance,
                                   precision=precision, force=force)
    elapsed = time.perf_counter() - t0
    lines = [f"exported {controller} as C99 ({precision}) from {dm.source}; sample time "
             f"{law.sample_time_s:g} s; {elapsed:.1f} s"]
    lines += [f"  warning: {w}" for w in warnings]
    lines += [f"  {p}" for p in files]
    lines.append(f"  provenance: {provenance.text}")
    return {"controller": controller, "format": export_format, "precision": precision,
            "design_model": dm.source, "sample_time_s": law.sample_time_s,
            "provenance": provenance.text, "warnings": warnings,
            "files": [str(p) for p in files], "elapsed_s": elapsed, "text": "\n".join(lines)}
