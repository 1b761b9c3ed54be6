"""The controllers of the workbench by name, each designed from a :class:`DesignModel`.

One factory per name, so that ``tlw design --controller NAME`` and the robustness sweeps build
every controller the same way: designed at the nominal plant (the model), then run unchanged
on the swept plants. The settings here are the defaults a user gets; each controller's module
documents its own rules.
"""

from __future__ import annotations

from typing import Callable

from .base import Controller, DeadZoneCompensation, DesignError
from .plant_model import DesignModel

__all__ = ["CONTROLLERS", "build_controller", "CONTROLLER_NAMES"]


def _pi(dm: DesignModel) -> Controller:
    from .pid_tuning import tune_pid
    return tune_pid(dm, kind="pi", dead_zone=DeadZoneCompensation(dm.dead_zone_V))


def _pid(dm: DesignModel) -> Controller:
    from .pid_tuning import tune_pid
    return tune_pid(dm, kind="pid", dead_zone=DeadZoneCompensation(dm.dead_zone_V))


def _statefb(dm: DesignModel) -> Controller:
    from .statefb import StateFeedback
    return StateFeedback(dm, method="place")


def _lqr(dm: DesignModel) -> Controller:
    from .statefb import StateFeedback
    return StateFeedback(dm, method="lqr")


def _deadbeat(dm: DesignModel) -> Controller:
    from .deadbeat import default_deadbeat
    return default_deadbeat(dm, STEP_M)


def _mpc(dm: DesignModel) -> Controller:
    from .mpc import MPC
    return MPC(dm, horizon=20)


def _adaptive(dm: DesignModel) -> Controller:
    from .adaptive import SelfTuningController
    return SelfTuningController(dm)


def _fuzzy(dm: DesignModel) -> Controller:
    # The PD slope at the origin (3 V/m, 0.05 V s/m) and a 0.15 V output scale beyond the
    # dead zone: the settings that reach the target without a limit cycle (design/fuzzy.py).
    from .fuzzy import FuzzyPD
    return FuzzyPD.from_pd_gains(3.0, 0.05, output_scale_V=0.15, sample_time_s=dm.sample_time_s,
                                 dead_zone_V=dm.dead_zone_V, dead_zone_threshold_V=1e-3)


def _sequence(dm: DesignModel) -> Controller:
    from .sequence import default_sequence
    return default_sequence(dm)


def _gain_scheduled(dm: DesignModel) -> Controller:
    from .adaptive import GainScheduledController
    return GainScheduledController(dm.params, sample_time_s=dm.sample_time_s,
                                   stroke_m=dm.operating_stroke_m)


#: Size of the reference step the designs are sized for and evaluated with [m].
STEP_M = 0.01

CONTROLLERS: dict[str, Callable[[DesignModel], Controller]] = {
    "pi": _pi, "pid": _pid, "statefb": _statefb, "lqr": _lqr, "deadbeat": _deadbeat,
    "mpc": _mpc, "adaptive": _adaptive, "fuzzy": _fuzzy, "sequence": _sequence,
    "gainsched": _gain_scheduled,
}
CONTROLLER_NAMES = tuple(CONTROLLERS)


def build_controller(name: str, dm: DesignModel) -> Controller:
    """Design controller ``name`` from the model; DesignError for an unknown name."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise DesignError(f"--controller: expected one of {[*CONTROLLERS, 'all']}, got {name!r}") from None
    return factory(dm)
