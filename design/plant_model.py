"""The model a controller is designed from: valve command [V] -> stroke [m], linear.

Either the plant's own linearisation (the bundled default, the paper's plant) or an identified
model file (``tlw identify ... --out model.json``). Both end as a :class:`DesignModel`: the
continuous or discrete python-control system, its discretisation at the controller's sample
time (zero-order hold), the operating point, the valve's command limit and dead zone, and the
nonlinear plant's parameters on which the design is evaluated.

The linearisation is taken at the centred valve (the holding point, where the flow-pressure
coefficient is smallest and the damping lowest: the worst case of valve-controlled axes), with
the dead zone compensated (the controllers add its inverse) and without the Coulomb friction,
whose regularised slope at rest would otherwise appear as a large viscous damping that the
real stick-slip friction does not give.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import control
import numpy as np

from tlw.identify.modelfile import GreyBoxModel, load_model
from tlw.identify.experiment import IdentificationError
from tlw.identify.models import LinearModel, inverse_zoh, zoh_with_delay
from tlw.plant.linearise import linearise
from tlw.plant.frozen_systems import read_only_system
from tlw.plant.params import PlantParams

from .base import DesignError

__all__ = ["DesignModel", "design_model_from_plant", "design_model_from_file", "design_model_from_linear"]


@dataclass(frozen=True, eq=False)
class DesignModel:
    """command [V] -> stroke [m] at the operating point, continuous and at ``sample_time_s``.

    Attributes
    ----------
    sys_c, sys_d : control.StateSpace
        The continuous model (None if only a discrete one is known) and the discrete one.
    sample_time_s : float
        Sample time of ``sys_d`` [s].
    params : PlantParams
        The plant's parameters (stroke range, command limit, dead zone, stand).
    operating_stroke_m : float
        Stroke of the operating point [m].
    source : str
        Where the model came from, for messages and reports.
    dead_zone_in_model : bool
        The model already carries the dead zone's loss of gain (not compensated again).
    input_delay_s : float
        Input delay of the model [s].
    notes : tuple of str
        Notes on the model for the reports.
    kind : {"plant", "identified"}
        A linearisation of the physical model, or a linear model from stand data.
    identified : LinearModel or None
        The identified model of kind "identified" (its covariance gives the draws the designs
        are checked over).
    """

    sys_c: control.StateSpace | None
    sys_d: control.StateSpace
    sample_time_s: float
    params: PlantParams
    operating_stroke_m: float
    source: str
    dead_zone_in_model: bool = False
    input_delay_s: float = 0.0
    notes: tuple[str, ...] = ()
    #: "plant" (a linearisation of the physical model, its parameters known or fitted) or
    #: "identified" (a linear model from stand data, its states of unknown meaning, its gain
    #: known to the identification's accuracy): designs keep more reserve from the latter.
    kind: str = "plant"
    #: The identified linear model a design model of kind "identified" was made from (its
    #: covariance gives the draws the designs are checked over), or None.
    identified: LinearModel | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "sys_c", read_only_system(self.sys_c))
        object.__setattr__(self, "sys_d", read_only_system(self.sys_d))
        object.__setattr__(self, "notes", tuple(self.notes))

    @property
    def command_limit_V(self) -> float:
        return self.params.valve.command_max_V

    @property
    def dead_zone_V(self) -> float:
        """The dead zone the controllers compensate [V]: none if the model already carries
        its (averaged) loss of gain, so that it is compensated exactly once."""
        return 0.0 if self.dead_zone_in_model else self.params.valve.dead_zone_V

    def with_sample_time(self, sample_time_s: float) -> "DesignModel":
        """The same model at another sample time ``sample_time_s`` [s] (a discrete model
        through its continuous ZOH equivalent, :func:`_d2c`)."""
        sys_c = self.sys_c
        if sys_c is None:
            sys_c = control.ss(*_d2c(self.sys_d, self.sample_time_s))
        if self.input_delay_s > 0:
            raise DesignError("with_sample_time: a model with an input delay is resampled from its "
                              "file (design_model_from_file with sample_time_s)")
        return replace(self, sys_c=sys_c, sys_d=control.c2d(sys_c, sample_time_s, "zoh"),
                       sample_time_s=sample_time_s)


def design_model_from_plant(params: PlantParams, *, sample_time_s: float | None = None,
                            stroke_m: float | None = None) -> DesignModel:
    """The plant ``params`` linearised at the holding point at ``stroke_m`` [m] (default
    mid-stroke), sampled at ``sample_time_s`` [s] (default the stand's), see the module
    docstring."""
    g = params.geometry
    stroke = g.mid_stroke_m if stroke_m is None else stroke_m
    ts = 1.0 / params.stand.sample_rate_Hz if sample_time_s is None else sample_time_s
    lin = linearise(params.replace("cylinder", coulomb_friction_N=0.0), stroke, 0.0,
                    dead_zone="compensated")
    sys_c = control.ss(lin.ss.A, lin.ss.B, lin.ss.C[:1], lin.ss.D[:1])
    return DesignModel(sys_c, control.c2d(sys_c, ts, "zoh"), ts, params, stroke,
                       f"linearisation at stroke {stroke:.4g} m")


def design_model_from_file(path: str | Path, params: PlantParams, *,
                           sample_time_s: float | None = None) -> DesignModel:
    """The identified model file ``path``: a linear model (command -> stroke), or a grey-box
    model whose parameters replace ``params`` and are then linearised; at ``sample_time_s``
    [s] (default the model's)."""
    model = load_model(path)
    if isinstance(model, GreyBoxModel):
        dm = design_model_from_plant(model.params, sample_time_s=sample_time_s)
        return DesignModel(dm.sys_c, dm.sys_d, dm.sample_time_s, model.params, dm.operating_stroke_m,
                           f"grey-box model {Path(path).name}, linearised")
    if not isinstance(model, LinearModel):
        raise DesignError(f"{path}: expected a linear or grey-box model file")
    return design_model_from_linear(model, params, name=Path(path).name, sample_time_s=sample_time_s)


def design_model_from_linear(model: LinearModel, params: PlantParams, *, name: str,
                             sample_time_s: float | None = None) -> DesignModel:
    """The design model of an identified linear model (what :func:`design_model_from_file`
    makes of a model file; also of the drawn variants of one).

    Parameters
    ----------
    model : LinearModel
        From command_V to stroke_m.
    params : PlantParams
        The plant's parameters (limits, dead zone, the stand's sample rate).
    name : str
        The model's name in the design model's source.
    sample_time_s : float or None
        The controller's sample time [s] (default the stand's).
    """
    path = name
    if model.input_names != ("command_V",) or model.output_names != ("stroke_m",):
        raise DesignError(f"{path}: expected a model from command_V to stroke_m, got "
                          f"{list(model.input_names)} -> {list(model.output_names)}")
    settings = model.settings
    g = params.geometry
    op = settings.get("operating_point") or {}
    stroke = float(op.get("stroke_m", g.mid_stroke_m))
    notes = []
    if op:
        notes.append(f"operating point from the model: stroke {stroke:.4g} m, command bias "
                     f"{op['command_bias_V']:+.3g} V ({op['stroke_rate_m_per_s'] * 1e3:+.3g} mm/s), "
                     f"payload {op['payload_kg']:g} kg")
    in_model = settings.get("dead_zone") == "inside"
    if in_model:
        notes.append("the model's data crossed the valve's dead zone, so its gain already carries the "
                     "dead zone's averaged loss: designed without dead-zone compensation")
    delay = model.input_delay_s
    sys = control.ss(model.sys)
    ts = 1.0 / params.stand.sample_rate_Hz if sample_time_s is None else sample_time_s
    common = dict(params=params, operating_stroke_m=stroke, dead_zone_in_model=in_model,
                  input_delay_s=delay, kind="identified", identified=model)
    if model.is_continuous:
        if delay > 0:
            # Discrete: the exact delayed ZOH; continuous: a second-order Pade approximation
            # (for the continuous-time designs and the loop plots only).
            sys_d = control.ss(*zoh_with_delay(sys, ts, delay), ts)
            sys_c = control.ss(sys * control.tf(*control.pade(delay, 2)))
            notes.append(f"input delay {delay * 1e3:.3g} ms: exact in the sampled model, Pade (2, 2) "
                         f"in the continuous one")
        else:
            sys_c, sys_d = sys, control.c2d(sys, ts, "zoh")
        return DesignModel(sys_c, sys_d, ts, source=f"model file {name}", notes=tuple(notes), **common)
    dt = float(model.sys.dt)
    if np.isclose(ts, dt, rtol=1e-9):
        return DesignModel(None, sys, dt, source=f"model file {name}", notes=tuple(notes), **common)
    # A discrete model is resampled to the controller's rate through its continuous
    # equivalent (d2c, ZOH).
    try:
        sys_c = control.ss(*_d2c(sys, dt))
    except DesignError as exc:
        raise DesignError(f"{path}: {exc} (--sample-time {dt:g})") from None
    notes.append(f"resampled from the model's {dt:g} s to {ts:g} s through its continuous equivalent")
    return DesignModel(sys_c, control.c2d(sys_c, ts, "zoh"), ts, source=f"model file {name} (resampled)",
                       notes=tuple(notes), **common)


def _d2c(sys: control.StateSpace, ts: float):
    """Inverse ZOH of a discrete system (:func:`tlw.identify.models.inverse_zoh`)."""
    try:
        a, b = inverse_zoh(sys.A, sys.B, ts)
    except IdentificationError as exc:
        raise DesignError(f"{exc}; design at its own sample time") from None
    return a, b, np.asarray(sys.C), np.asarray(sys.D)
