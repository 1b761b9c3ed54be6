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

from dataclasses import dataclass
from pathlib import Path

import control
import numpy as np

from tlw.identify.modelfile import GreyBoxModel, load_model
from tlw.identify.models import LinearModel
from tlw.plant.linearise import linearise
from tlw.plant.params import PlantParams

from .base import DesignError

__all__ = ["DesignModel", "design_model_from_plant", "design_model_from_file"]


@dataclass(frozen=True, eq=False)
class DesignModel:
    """command [V] -> stroke [m] at the operating point, continuous and at ``sample_time_s``."""

    sys_c: control.StateSpace | None
    sys_d: control.StateSpace
    sample_time_s: float
    params: PlantParams
    operating_stroke_m: float
    source: str

    @property
    def command_limit_V(self) -> float:
        return self.params.valve.command_max_V

    @property
    def dead_zone_V(self) -> float:
        return self.params.valve.dead_zone_V

    def with_sample_time(self, sample_time_s: float) -> "DesignModel":
        """The same model at another sample time (a discrete model through its continuous
        ZOH equivalent, :func:`_d2c`)."""
        sys_c = self.sys_c
        if sys_c is None:
            sys_c = control.ss(*_d2c(self.sys_d, self.sample_time_s))
        return DesignModel(sys_c, control.c2d(sys_c, sample_time_s, "zoh"), sample_time_s,
                           self.params, self.operating_stroke_m, self.source)


def design_model_from_plant(params: PlantParams, *, sample_time_s: float | None = None,
                            stroke_m: float | None = None) -> DesignModel:
    """The plant linearised at the holding point (see the module docstring)."""
    g = params.geometry
    stroke = 0.5 * (g.stroke_min_m + g.stroke_max_m) if stroke_m is None else stroke_m
    ts = 1.0 / params.stand.sample_rate_Hz if sample_time_s is None else sample_time_s
    lin = linearise(params.replace("cylinder", coulomb_friction_N=0.0), stroke, 0.0,
                    dead_zone="compensated")
    sys_c = control.ss(lin.ss.A, lin.ss.B, lin.ss.C[:1], lin.ss.D[:1])
    return DesignModel(sys_c, control.c2d(sys_c, ts, "zoh"), ts, params, stroke,
                       f"linearisation at stroke {stroke:.4g} m")


def design_model_from_file(path: str | Path, params: PlantParams, *,
                           sample_time_s: float | None = None) -> DesignModel:
    """An identified model file: a linear model (command -> stroke), or a grey-box model whose
    parameters replace ``params`` and are then linearised."""
    model = load_model(path)
    if isinstance(model, GreyBoxModel):
        dm = design_model_from_plant(model.params, sample_time_s=sample_time_s)
        return DesignModel(dm.sys_c, dm.sys_d, dm.sample_time_s, model.params, dm.operating_stroke_m,
                           f"grey-box model {Path(path).name}, linearised")
    if not isinstance(model, LinearModel):
        raise DesignError(f"{path}: expected a linear or grey-box model file")
    if model.input_names != ("command_V",) or model.output_names != ("stroke_m",):
        raise DesignError(f"{path}: expected a model from command_V to stroke_m, got "
                          f"{list(model.input_names)} -> {list(model.output_names)}")
    sys = control.ss(model.sys)
    g = params.geometry
    stroke = 0.5 * (g.stroke_min_m + g.stroke_max_m)
    if model.is_continuous:
        ts = 1.0 / params.stand.sample_rate_Hz if sample_time_s is None else sample_time_s
        return DesignModel(sys, control.c2d(sys, ts, "zoh"), ts, params, stroke, f"model file {Path(path).name}")
    ts = float(model.sys.dt)
    if sample_time_s is not None and not np.isclose(sample_time_s, ts, rtol=1e-9):
        # A discrete model is resampled through its continuous equivalent (d2c, ZOH).
        sys_c = control.ss(*_d2c(sys, ts))
        return DesignModel(sys_c, control.c2d(sys_c, sample_time_s, "zoh"), sample_time_s, params, stroke,
                           f"model file {Path(path).name} (resampled)")
    return DesignModel(None, sys, ts, params, stroke, f"model file {Path(path).name}")


def _d2c(sys: control.StateSpace, ts: float):
    """Inverse ZOH: logm of the augmented matrix [[A_d, B_d], [0, I]] is T [[A_c, B_c], [0, 0]]
    (no inversion of A_d - I, so an integrator near z = 1 is fine; a real eigenvalue <= 0 has
    no continuous equivalent)."""
    from scipy.linalg import logm
    ad, bd = np.asarray(sys.A), np.asarray(sys.B)
    n, m = bd.shape
    eig = np.linalg.eigvals(ad)
    if np.any((np.abs(eig.imag) < 1e-12) & (eig.real <= 0)):
        raise DesignError("model has a real eigenvalue <= 0 at its sample time: it has no "
                          "continuous ZOH equivalent; design at its own sample time")
    big = np.block([[ad, bd], [np.zeros((m, n)), np.eye(m)]])
    log = np.real(logm(big)) / ts
    return log[:n, :n], log[:n, n:], np.asarray(sys.C), np.asarray(sys.D)
