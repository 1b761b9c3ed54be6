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
    # The valve-controlled axis's gain is capped by the hydraulic resonance (6 dB gain margin:
    # crossover near zeta w0), so the Coulomb friction, which at that gain acts as a velocity
    # dead band of about a millimetre of error, is overcome by the integral alone. pidtune's
    # 60 deg puts the integral zero near the crossover (Ti = 2 s), and friction turns its 30 %
    # overshoot into a slowly decaying millimetre swing that outlasts a 40 s run. At 80 deg kp
    # stays at the gain margin and the integral zero moves well below the crossover (Ti = 7 s);
    # the set-point weight b = 0.3 removes most of the overshoot the zero adds to a step.
    # The inverse dead zone's ramp is 10 uV wide, narrower than any holding opening: holding
    # takes an effective opening of a few mV (the valve's leakage drives the centred valve's
    # piston at about 1 mm/s). A 10 mV ramp followed by the valve's 0.3 V dead zone passes
    # nothing below 9.7 mV (3 mm of error at this kp) and has a slope of 31 from there to
    # 10 mV, where the holding opening lies: 30 dB above the design's gain, the loop hunts.
    from .pid_tuning import tune_pid
    return tune_pid(dm, kind="pi", phase_margin_deg=80.0, setpoint_weight_b=0.3,
                    gain_margin_dB=_gain_margin_dB(dm),
                    dead_zone=DeadZoneCompensation(dm.dead_zone_V, threshold_V=1e-5))


def _gain_margin_dB(dm: DesignModel) -> float:
    # 6 dB on the plant's own linearisation; 1 dB more on an identified model, whose gain is
    # known to 5-11 % (0.4-0.9 dB) at the centred valve (tests/test_hold_model.py): designed
    # at 6 dB from such models, the PI met 5.5 dB on the plant.
    return 6.0 if dm.kind == "plant" else 7.0


def _pid(dm: DesignModel) -> Controller:
    # As the PI (see _pi). The derivative raises the controller's gain at the resonance
    # (kd w0 against kp), where the gain margin binds; Ti/Td = 300 keeps that to about half of
    # kp, so kp stays within 2 % of the PI's (at Ti/Td = 100 it drops by 28 %).
    from .pid_tuning import tune_pid
    return tune_pid(dm, kind="pid", phase_margin_deg=80.0, ti_td_ratio=300.0, setpoint_weight_b=0.3,
                    gain_margin_dB=_gain_margin_dB(dm),
                    dead_zone=DeadZoneCompensation(dm.dead_zone_V, threshold_V=1e-5))


def _statefb(dm: DesignModel) -> Controller:
    # Observing the pressures where the model allows, the fastest Bessel poles whose own loop
    # (Kalman filter included) keeps the margins with reserve (design/margin_tuning.py).
    from .margin_tuning import margin_tuned
    return margin_tuned(dm, "place")


def _lqr(dm: DesignModel) -> Controller:
    from .margin_tuning import margin_tuned
    return margin_tuned(dm, "lqr")


def _deadbeat(dm: DesignModel) -> Controller:
    from .deadbeat import default_deadbeat
    return default_deadbeat(dm, STEP_M)


def _mpc(dm: DesignModel) -> Controller:
    # The fastest input weight whose own loop (Kalman filter included) keeps the margins with
    # reserve on the design model (design/mpc.py, margin_tuned).
    from .mpc import margin_tuned
    return margin_tuned(dm, horizon=20)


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
    """Design controller ``name`` from the design model ``dm``; DesignError for an unknown name."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise DesignError(f"--controller: expected one of {[*CONTROLLERS, 'all']}, got {name!r}") from None
    return factory(dm)
