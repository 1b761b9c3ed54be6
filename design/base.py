"""What every controller of the design layer shares: one step interface and the limits.

A controller runs in discrete time at ``sample_time_s`` with a zero-order hold: at each sample
the closed-loop runner calls ``step(reference_m, measurement)`` and applies the returned valve
command [V] until the next sample. ``measurement`` is the stand's measured vector in the fixed
order of :data:`MEASURED` (stroke [m], chamber pressures [Pa]); a controller that needs only the
position reads ``measurement[0]``. Controllers keep their own state (integrators, observers,
recursive estimates) and are reset with ``reset()``. Every controller saturates its command to
+-``command_limit_V`` itself, so that its anti-windup knows what was applied.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any

import numpy as np

from tlw.plant.errors import TlwError

__all__ = ["MEASURED", "Controller", "DesignError", "DeadZoneCompensation", "saturate"]

#: The measured signals a controller receives, in this order.
MEASURED = ("stroke_m", "pressure_1_Pa", "pressure_2_Pa")


class DesignError(TlwError, ValueError):
    """A design that cannot meet its target, or bad design settings: one line, says why."""


def saturate(u: float, limit: float) -> float:
    """Clip ``u`` to +-``limit``."""
    return min(max(u, -limit), limit)


@dataclass(frozen=True)
class DeadZoneCompensation:
    """Inverse of the amplifier's dead zone: adds +-``width_V`` to a command outside
    +-``threshold_V`` (a smooth ramp inside, so that a command near zero does not chatter)."""

    width_V: float
    threshold_V: float = 0.01

    def __call__(self, u: float) -> float:
        if self.width_V <= 0.0:
            return u
        if abs(u) >= self.threshold_V:
            return u + np.copysign(self.width_V, u)
        return u * (1.0 + self.width_V / self.threshold_V)


class Controller(abc.ABC):
    """Base of the discrete controllers. Subclasses implement ``_step`` and ``_reset``.

    Parameters stored by subclasses; ``sample_time_s`` [s] and ``command_limit_V`` [V] are
    common to all.
    """

    name = "controller"

    def __init__(self, sample_time_s: float, command_limit_V: float = 10.0) -> None:
        if not (np.isfinite(sample_time_s) and sample_time_s > 0):
            raise DesignError(f"sample_time_s: expected a positive sample time, got {sample_time_s}")
        if not (np.isfinite(command_limit_V) and command_limit_V > 0):
            raise DesignError(f"command_limit_V: expected a positive limit, got {command_limit_V}")
        self.sample_time_s = float(sample_time_s)
        self.command_limit_V = float(command_limit_V)

    def step(self, reference_m: float, measurement: np.ndarray) -> float:
        """The command [V] for this sample, saturated to the limit, for the reference stroke
        ``reference_m`` [m] and ``measurement``, the stand's measured vector (SI units)."""
        return saturate(float(self._step(float(reference_m), np.asarray(measurement, float))),
                        self.command_limit_V)

    def reset(self) -> None:
        """Back to the initial state (integrators, observers, estimates)."""
        self._reset()

    @abc.abstractmethod
    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        """One sample of the control law (before saturation)."""

    @abc.abstractmethod
    def _reset(self) -> None:
        """Clear the controller's state."""

    def measurement_law(self):
        """The controller's linear law, for verifying it on any linear plant, or None.

        A discrete python-control ``StateSpace`` at the rate the controller computes new
        commands, inputs ``(reference_m, stroke_m, pressure_1_Pa, pressure_2_Pa)`` (the
        reference, then :data:`MEASURED`), output the command [V] before saturation and
        dead-zone compensation. None for a controller without a linear law (fuzzy, adaptive,
        phase-sequenced): those are verified on the nonlinear plant only.
        """
        return None

    def describe(self) -> dict[str, Any]:
        """Gains and settings as a JSON-able dict (what ``tlw design`` writes)."""
        return {"controller": self.name, "sample_time_s": self.sample_time_s,
                "command_limit_V": self.command_limit_V}
