"""MATLAB interchange: a designed controller as a MATLAB v5 ``.mat`` file.

The linear part of a controller is its :meth:`~tlw.design.base.Controller.measurement_law`,
the discrete state-space system the plant verification closes around the plant
(:mod:`tlw.design.verification`): written as it is, not linearised again. A MATLAB user runs
``load pi.mat`` and then the lines in ``howto``. The variables (2-D doubles unless said):

===================  =====================================================================
A, B, C, D, Ts       the law v = K w: discrete, at the rate the controller computes commands
InputDelay           0 (a discrete system's delay is inside its matrices)
InputName            cellstr: reference_m, stroke_m, pressure_1_Pa, pressure_2_Pa
OutputName           cellstr: command_V (the law's output v, before the nonlinear parts)
StateName            cellstr: x1, x2, ... (the controller's states: integrators, observer,
                     reference model; the zero state is the controller's reset)
InputOffset          (4 x 1) what the inputs are deviations from: w = [r; y; p1; p2] -
                     InputOffset. 0 for a law on absolute signals (PID); NaN where the
                     controller takes the first measurement after a reset (see
                     nonlinear.operating_point); 0 on inputs the law does not use
command_limit_V      [low, high]: the final saturation of the command [V]
law_output_limit_V   [low, high]: where the law's output is clipped before the dead-zone
                     inverse [V] ([-Inf, Inf]: not clipped there)
parameters           struct: the controller's scalar settings and gains, units in the names
                     (kp_V_per_m, ki_V_per_m_s, integral_time_s, N_u_V_per_m, ...)
nonlinear            struct: what an ``ss`` cannot hold, as documented fields: the order of
                     the chain (chain), feedforward_V, dead_zone_V, dead_zone_threshold_V,
                     dead_zone_inverse, anti_windup, operating_point, valid_while, and for the
                     MPC its constraints
tlw                  struct as in :mod:`tlw.identify.matfile`, kind ``'controller'``, with
                     controller (its name), linear_law ('whole controller', 'fine phase
                     only' or 'none') and source_model_sha256 (the model file designed from)
howto                char: the MATLAB lines that build the law and apply the nonlinear parts
===================  =====================================================================

A controller without a linear law (fuzzy, adaptive, gain-scheduled) gets no A, B, C, D, Ts,
names or offsets: its file holds the parameters and says so in ``howto``. The sequence
controller's file holds the law of its fine phase (``tlw.linear_law = 'fine phase only'``).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any, Mapping

import control
import numpy as np

from tlw.plant.key_names import DIMENSIONLESS, has_unit
from tlw.identify.matfile import (MatFileError, check_mat_path, file_sha256, header, mat_bytes,
                                  system_variables, write_mat)

from .base import Controller, DeadZoneCompensation
from .deadbeat import DampedDeadBeat
from .mpc import MPC
from .pid import PID
from .sequence import SequenceController
from .statefb import StateFeedback

__all__ = ["exported_law", "parameter_variables", "controller_mat_variables",
           "controller_mat_bytes", "write_controller_mat"]

#: describe() keys that are results or bookkeeping, not settings of the law.
_NOT_PARAMETERS = {"tuning", "steps", "fallbacks", "qp_size", "solver_settings", "phase_transitions",
                   "operating_point", "operating_point_m", "operating_stroke_m", "controller"}
def exported_law(controller: Controller) -> tuple[control.StateSpace | None, str]:
    """(law, scope): the controller's ``measurement_law()`` and 'whole controller'; for a
    phase-sequenced controller, its fine phase's law and 'fine phase only'; (None, 'none')
    without one."""
    law = controller.measurement_law()
    if law is not None:
        return law, "whole controller"
    fine = getattr(controller, "fine", None)
    if isinstance(fine, Controller) and fine.measurement_law() is not None:
        return fine.measurement_law(), "fine phase only"
    return None, "none"


def _field(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", name)[:63]


def parameter_variables(description: Mapping[str, Any]) -> dict[str, float]:
    """The scalar settings of ``description`` (``controller.describe()``) as MATLAB struct
    fields with units in their names (nested dicts flattened, e.g. ``fine_kp_V_per_m``);
    booleans, text, lists and None left out (the law and the ``nonlinear`` fields hold what they
    say)."""
    out: dict[str, float] = {}

    def walk(d: Mapping[str, Any], path: tuple[str, ...]) -> None:
        for key, value in d.items():
            if not path and key in _NOT_PARAMETERS:
                continue
            if isinstance(value, Mapping):
                walk(value, (*path, key))
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                continue
            if not math.isfinite(float(value)):
                continue
            if not (key in DIMENSIONLESS or has_unit(key)):
                continue                     # a number of unknown unit is not exported unnamed
            name = key
            prefix = [p for p in path if p not in ("weights", "constraints")]
            out[_field("_".join((*prefix, name)))] = float(value)

    walk(description, ())
    return out


def _dead_zone(controller: Controller) -> DeadZoneCompensation:
    dz = getattr(controller, "dead_zone", None)
    if isinstance(dz, DeadZoneCompensation):
        return dz
    if isinstance(controller, MPC):            # MPC keeps the width; its inverse uses the default ramp
        return DeadZoneCompensation(controller.dead_zone_V)
    return DeadZoneCompensation(0.0)


_DZ_TEXT = ("u = v + sign(v)*dead_zone_V where |v| >= dead_zone_threshold_V, else "
            "v*(1 + dead_zone_V/dead_zone_threshold_V) (a ramp, so that a command near 0 does not chatter)")
_FIRST = "the first measurement after a reset (stroke, and the pressures where measured)"


def _nonlinear(controller: Controller, law: control.StateSpace | None) -> tuple[dict, np.ndarray, float]:
    """(nonlinear struct, InputOffset, law output limit [V]) of the controller's class."""
    target = controller.fine if isinstance(controller, SequenceController) else controller
    limit = controller.command_limit_V
    dz = _dead_zone(target)
    used = np.zeros(4, bool)
    if law is not None:
        used = np.any(np.asarray(law.B) != 0, axis=0) | np.any(np.asarray(law.D) != 0, axis=0)
    info = {"feedforward_V": 0.0, "dead_zone_V": float(dz.width_V),
            "dead_zone_threshold_V": float(dz.threshold_V), "dead_zone_inverse": _DZ_TEXT,
            "chain": ("v = law(w - InputOffset) + feedforward_V; v = sat(v, law_output_limit_V); "
                      "u = dead_zone_inverse(v); u = sat(u, command_limit_V)")}
    offset = np.zeros(4)
    law_limit = limit - dz.width_V
    if isinstance(target, PID):
        law_limit = math.inf
        info["feedforward_V"] = float(target.feedforward)
        info["anti_windup"] = {
            "back-calculation": "back-calculation: the integral state also gets "
                                "Ts/tracking_time_s*(u - dead_zone_inverse(v)) each sample",
            "clamping": "clamping: the integral stops while the command is saturated and the error "
                        "would drive it deeper",
            None: "none"}[target.anti_windup]
        info["operating_point"] = ("none: the law acts on the absolute reference and stroke; after a "
                                   "reset at r != 0 the first sample sets the integral to kp*(1 - b)*r "
                                   "and the derivative without a kick (the zero state is a start at r = y = 0)")
        info["valid_while"] = "the command is not saturated"
    elif isinstance(target, (StateFeedback, DampedDeadBeat)):
        given = getattr(target, "_op_given", None)          # the constructor's operating_point
        op = np.full(3, np.nan) if given is None else np.asarray(given, float)
        offset = np.r_[op[0], op]
        info["anti_windup"] = ("the integral stops while |v| > law_output_limit_V, and the observer is "
                               "driven by the clipped v (the ss is driven by its own v)")
        info["operating_point"] = ("InputOffset as constructed" if given is not None else
                                   f"InputOffset NaN: {_FIRST}, for the reference and the stroke alike")
        info["valid_while"] = ("|v| <= law_output_limit_V and the reference model's own command within "
                               "law_output_limit_V (it is clipped there)")
    elif isinstance(target, MPC):
        op = math.nan if target.operating_stroke_m is None else float(target.operating_stroke_m)
        offset = np.array([op, op, 0.0, 0.0])
        lo, hi = target.stroke_limits_m
        info.update(
            anti_windup="constraints of the QP: the law is the unconstrained solution",
            operating_point=("InputOffset as constructed (operating_stroke_m)" if math.isfinite(op) else
                             "InputOffset NaN: the first measured stroke after a reset"),
            valid_while=("no QP constraint active: |v| below law_output_limit_V, the rate limit and "
                         "the soft stroke limits; reference_m is the output of the move profile "
                         "(move_limits), a nonlinear reference generator outside the law"),
            rate_limit_V_per_sample=math.inf if target.rate_limit_V is None else float(target.rate_limit_V),
            stroke_limits_m=np.array([[lo, hi]]),
            move_limits="none" if target.move_limits is None else
            f"velocity {target.move_limits.velocity_m_per_s:g} m/s, acceleration "
            f"{target.move_limits.acceleration_m_per_s2:g} m/s^2")
    else:
        info["anti_windup"] = info["operating_point"] = info["valid_while"] = (
            "the controller is nonlinear as a whole (no linear law): see the parameters")
    if isinstance(controller, SequenceController):
        info["valid_while"] = ("the fine phase only (entered when braking brings |r - y| to fine_entry_m, "
                               "or at a start within traverse_entry_m; the law restarts from its zero "
                               "state at each entry); " + info["valid_while"])
    offset = np.where(used, offset, 0.0)
    return info, offset, law_limit


def _controller_howto(file_name: str, scope: str) -> str:
    if scope == "none":
        return "\n".join([f"load('{file_name}')",
                          "% this controller has no linear law (fuzzy, adaptive or gain-scheduled): "
                          "parameters and nonlinear describe it; no ss object can be built"])
    lines = [f"load('{file_name}')",
             "K = ss(A, B, C, D, Ts, 'InputName', InputName, 'OutputName', OutputName, "
             "'StateName', StateName);",
             "% K is the LINEAR law only, v = K applied to w = [reference_m; stroke_m; pressure_1_Pa; "
             "pressure_2_Pa] - InputOffset",
             "% (NaN in InputOffset: the first measurement after a reset, see nonlinear.operating_point).",
             "% Not in K (an ss cannot hold them; see the struct nonlinear): the saturations, the "
             "dead-zone inverse, the anti-windup:",
             "sat = @(x, lim) min(max(x, lim(1)), lim(2));",
             "dzinv = @(v) v + sign(v).*nonlinear.dead_zone_V.*(abs(v) >= nonlinear.dead_zone_threshold_V) "
             "+ v.*(nonlinear.dead_zone_V./nonlinear.dead_zone_threshold_V).*(abs(v) < nonlinear.dead_zone_threshold_V);",
             "% each sample: v = (output of K) + nonlinear.feedforward_V; "
             "u = sat(dzinv(sat(v, law_output_limit_V)), command_limit_V);"]
    if scope == "fine phase only":
        lines.append("% the law of the fine phase only: traverse and brake are nonlinear (parameters)")
    return "\n".join(lines)


def controller_mat_variables(controller: Controller, *, name: str | None = None,
                             file_name: str | None = None,
                             source_model_sha256: str | None = None) -> dict:
    """The MATLAB variables of a controller (module docstring). ``name`` defaults to its
    ``describe()["controller"]``; ``file_name`` (for ``howto``) to ``<name>.mat``;
    ``source_model_sha256`` is the SHA-256 of the model file it was designed from."""
    if not isinstance(controller, Controller):
        raise MatFileError(f"controller: expected a tlw.design.base.Controller, got {type(controller).__name__}")
    description = controller.describe()
    name = str(description.get("controller", controller.name)) if name is None else name
    law, scope = exported_law(controller)
    info, offset, law_limit = _nonlinear(controller, law)
    v: dict[str, Any] = {}
    limit = controller.command_limit_V
    if law is not None:
        v.update(system_variables(law, input_names=list(law.input_labels),
                                  output_names=list(law.output_labels)))
        v["InputOffset"] = offset.reshape(-1, 1)
        v["law_output_limit_V"] = np.array([[-law_limit, law_limit]])
    v["command_limit_V"] = np.array([[-limit, limit]])
    v["parameters"] = parameter_variables(description)
    v["nonlinear"] = info
    v["tlw"] = header("controller", source_model_sha256=source_model_sha256, controller=name,
                      linear_law=scope)
    v["howto"] = _controller_howto(file_name or f"{_field(name)}.mat", scope)
    return v


def controller_mat_bytes(variables: Mapping[str, Any], *,
                         source_model_sha256: str | None = None) -> bytes:
    """The .mat file of :func:`controller_mat_variables` as bytes, for outputs written together
    (``tlw design``: the variables come from a worker process, the model file's hash is
    known to the caller); ``source_model_sha256`` goes into the header when given."""
    if source_model_sha256 is not None:
        variables = {**variables, "tlw": {**variables["tlw"], "source_model_sha256": source_model_sha256}}
    return mat_bytes(variables)


def write_controller_mat(controller: Controller, path: str | os.PathLike[str], force: bool = False, *,
                         name: str | None = None,
                         model_file: str | os.PathLike[str] | None = None) -> Path:
    """Write a controller as the .mat file ``path`` atomically (module docstring), replacing an
    existing file only with ``force``; ``name`` as for :func:`controller_mat_variables`;
    ``model_file``: the model file it was designed from (its SHA-256 is recorded)."""
    target = check_mat_path(path, force=force)
    sha = None if model_file is None else file_sha256(model_file)
    return write_mat(target, controller_mat_variables(controller, name=name, file_name=target.name,
                                                      source_model_sha256=sha), force=force)
