"""Discrete PID with setpoint weights, a filtered derivative and anti-windup; loop-shaping tuner.

The law is the one of Astrom & Hagglund, *Advanced PID Control* (2006), ch. 3, in the
implementation of Astrom & Murray, *Feedback Systems* (2nd ed., 2021), sec. 11.5 ("Implementation"):

    P(k) = kp (b r(k) - y(k))
    D(k) = ad D(k-1) + bd ((c r(k) - y(k)) - (c r(k-1) - y(k-1))),  ad = Tf/(Tf+h), bd = kd/(Tf+h)
    v(k) = P(k) + I(k) + D(k) + feedforward,  u(k) = sat(dead_zone(v(k)))
    I(k+1) = I(k) + ki h (r(k) - y(k)) + (h/Tt) (u(k) - dead_zone(v(k)))   (back-calculation)

The derivative is the backward difference of the first-order filtered derivative
kd s / (1 + Tf s), Tf = Td/N: its pole ad lies in [0, 1) for every N (stable, never ringing).
The integral is forward Euler. ``anti_windup="clamping"`` instead stops integrating while the
command is saturated and the error would drive it deeper (conditional integration, A&H sec. 3.5).

The tuner is :func:`tlw.design.pid_tuning.tune_pid`.
"""

from __future__ import annotations

import math
from typing import Any

import control
import numpy as np

from tlw.design.base import Controller, DeadZoneCompensation, DesignError, saturate
from tlw.plant.validate import finite_or_none

__all__ = ["PID", "PI"]

_ANTI_WINDUP = ("back-calculation", "clamping", None)


class PID(Controller):
    """Discrete PID on the stroke: ``u = kp (b r - y) + ki Int(r - y) + kd d/dt_filtered (c r - y)``.

    Parameters
    ----------
    kp : float
        Proportional gain [V/m].
    ki : float
        Integral gain [V/(m s)]; 0: no integral action.
    kd : float
        Derivative gain [V s/m]; 0: a PI.
    sample_time_s : float
        Sample time h [s].
    derivative_filter_N : float
        Derivative filter Tf = Td / N with Td = kd / kp (A&H: N = 2..20).
    derivative_filter_time_s : float, optional
        Tf [s] directly (overrides N; 0 is the unfiltered backward difference; needed if kp = 0).
    setpoint_weight_b, setpoint_weight_c : float
        Reference weights in the proportional and the derivative part (c = 0: no derivative kick).
    anti_windup : {"back-calculation", "clamping", None}
    tracking_time_s : float, optional
        Back-calculation tracking time Tt [s] (>= h); default sqrt(Ti Td) for a PID, Ti for a PI
        (A&H sec. 3.5), at least h.
    command_limit_V : float
        Saturation of the command [V].
    dead_zone : DeadZoneCompensation, optional
        Inverse dead zone applied to the law's output before saturation.
    feedforward : float
        Constant added to the law's output [V] (e.g. a holding offset; may be reassigned).

    Notes
    -----
    The settings are read-only after construction (a new gain means a new controller); only
    ``feedforward`` and ``tuning_`` may be reassigned.
    """

    name = "pid"
    _MUTABLE = ("feedforward", "tuning_")

    def __setattr__(self, key: str, value: Any) -> None:
        if getattr(self, "_built", False) and not key.startswith("_") and key not in self._MUTABLE:
            raise AttributeError(f"PID.{key}: read-only after construction; build a new PID")
        super().__setattr__(key, value)

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, *, sample_time_s: float,
                 derivative_filter_N: float = 10.0, derivative_filter_time_s: float | None = None,
                 setpoint_weight_b: float = 1.0, setpoint_weight_c: float = 0.0,
                 anti_windup: str | None = "back-calculation", tracking_time_s: float | None = None,
                 command_limit_V: float = 10.0, dead_zone: DeadZoneCompensation | None = None,
                 feedforward: float = 0.0) -> None:
        super().__init__(sample_time_s, command_limit_V)
        h = self.sample_time_s
        for key, val in (("kp", kp), ("ki", ki), ("kd", kd)):
            if not (np.isfinite(val) and val >= 0):
                raise DesignError(f"{key}: expected a finite gain >= 0, got {val}")
        if kp == ki == kd == 0:
            raise DesignError("gains: expected at least one of kp, ki, kd > 0, got all zero")
        if anti_windup not in _ANTI_WINDUP:
            raise DesignError(f"anti_windup: expected one of {_ANTI_WINDUP}, got {anti_windup!r}")
        for key, val in (("setpoint_weight_b", setpoint_weight_b), ("setpoint_weight_c", setpoint_weight_c),
                         ("feedforward", feedforward)):
            if not np.isfinite(val):
                raise DesignError(f"{key}: expected a finite number, got {val}")
        if dead_zone is not None and not isinstance(dead_zone, DeadZoneCompensation):
            raise DesignError(f"dead_zone: expected a DeadZoneCompensation or None, got {type(dead_zone).__name__}")
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        if derivative_filter_time_s is not None:
            if not (np.isfinite(derivative_filter_time_s) and derivative_filter_time_s >= 0):
                raise DesignError(f"derivative_filter_time_s: expected a time >= 0 s, got {derivative_filter_time_s}")
            tf = float(derivative_filter_time_s)
        elif kd == 0:
            tf = 0.0
        else:
            if not (np.isfinite(derivative_filter_N) and derivative_filter_N > 0):
                raise DesignError(f"derivative_filter_N: expected a positive number, got {derivative_filter_N}")
            if kp == 0:
                raise DesignError("derivative_filter_time_s: needed when kp = 0 (Td = kd/kp is undefined)")
            tf = self.kd / self.kp / float(derivative_filter_N)
        self.derivative_filter_N = float(derivative_filter_N)
        self.derivative_filter_time_s = tf
        self.setpoint_weight_b, self.setpoint_weight_c = float(setpoint_weight_b), float(setpoint_weight_c)
        self.anti_windup = anti_windup
        if tracking_time_s is None and anti_windup == "back-calculation" and ki > 0:
            if kp == 0:
                raise DesignError("tracking_time_s: needed when kp = 0 (Ti = kp/ki is zero)")
            ti, td = kp / ki, kd / kp
            tracking_time_s = max(math.sqrt(ti * td) if td > 0 else ti, h)
        if tracking_time_s is not None and not (np.isfinite(tracking_time_s) and tracking_time_s >= h):
            raise DesignError(f"tracking_time_s: expected at least one sample time ({h} s), got {tracking_time_s}")
        self.tracking_time_s = None if tracking_time_s is None else float(tracking_time_s)
        self.dead_zone = dead_zone
        self.feedforward = float(feedforward)
        self.tuning_ = None          # a tlw.design.pid_tuning.PIDTuning when tuned
        self._ad = tf / (tf + h)
        self._bd = self.kd / (tf + h)
        self._reset()
        self._built = True

    # ----------------------------------------------------------------- the law
    @property
    def integral_V(self) -> float:
        """The integral part's state [V]."""
        return self._i

    @property
    def integral_time_s(self) -> float:
        """Ti = kp / ki [s] (inf without integral action)."""
        return self.kp / self.ki if self.ki > 0 else math.inf

    @property
    def derivative_time_s(self) -> float:
        """Td = kd / kp [s]."""
        return self.kd / self.kp if self.kp > 0 else math.inf

    def reset(self, *, command_V: float | None = None) -> None:
        """Clear the state. At the first sample after a reset the derivative's memory starts (no
        kick) and the integral starts at kp (1 - b) r, the value that holds y = r at zero command
        (so that the setpoint weight acts on reference changes only, not on the absolute position);
        with ``command_V`` [V] it is set instead so that the first command equals it (bumpless
        transfer from manual or from another controller)."""
        self._reset()
        if command_V is not None:
            if not np.isfinite(command_V):
                raise DesignError(f"command_V: expected a finite command, got {command_V}")
            self._pending = float(command_V)

    def _reset(self) -> None:
        self._i = 0.0
        self._d = 0.0
        self._yd_old: float | None = None
        self._pending: float | None = None

    def _undo_dead_zone(self, u: float) -> float:
        dz = self.dead_zone
        if dz is None or dz.width_V <= 0:
            return u
        if abs(u) >= dz.threshold_V + dz.width_V:
            return u - math.copysign(dz.width_V, u)
        return u / (1.0 + dz.width_V / dz.threshold_V)

    def _step(self, reference_m: float, measurement: np.ndarray) -> float:
        y = float(measurement.reshape(-1)[0])
        r = reference_m
        e = r - y
        yd = self.setpoint_weight_c * r - y
        if self._yd_old is None:  # first sample after a reset
            self._yd_old = yd
            self._i = self.kp * (1.0 - self.setpoint_weight_b) * r
        p = self.kp * (self.setpoint_weight_b * r - y)
        self._d = self._ad * self._d + self._bd * (yd - self._yd_old)
        if self._pending is not None:
            self._i = self._undo_dead_zone(self._pending) - (p + self._d + self.feedforward)
            self._pending = None
        v = p + self._i + self._d + self.feedforward
        w = v if self.dead_zone is None else float(self.dead_zone(v))
        u = saturate(w, self.command_limit_V)
        if self.ki > 0:
            h = self.sample_time_s
            if self.anti_windup == "back-calculation":
                self._i += self.ki * h * e + h / self.tracking_time_s * (u - w)
            elif self.anti_windup != "clamping" or not ((w > u and e > 0) or (w < u and e < 0)):
                self._i += self.ki * h * e
        self._yd_old = yd
        return u

    # ----------------------------------------------------------- linear forms
    def _ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Error -> command state space (b = c = 1, no saturation): states [integral, derivative]."""
        a, b, c = [], [], []
        if self.ki > 0:
            a.append(1.0); b.append(self.ki * self.sample_time_s); c.append(1.0)  # noqa: E702
        if self.kd > 0:
            a.append(self._ad); b.append(1.0); c.append(self._bd * (self._ad - 1.0))  # noqa: E702
        return (np.diag(a).reshape(len(a), len(a)), np.array(b).reshape(-1, 1),
                np.array(c).reshape(1, -1), np.array([[self.kp + self._bd]]))

    def frequency_response(self, omega_rad_per_s: np.ndarray) -> np.ndarray:
        """C(e^{j w h}) of the error form, shape of ``omega_rad_per_s`` [rad/s] -> [V/m]."""
        z = np.exp(1j * np.asarray(omega_rad_per_s, float) * self.sample_time_s)
        out = self.kp + self.ki * self.sample_time_s / (z - 1.0)
        return out + self._bd * (z - 1.0) / (z - self._ad) if self.kd > 0 else out

    def to_tf(self) -> control.TransferFunction:
        """The controller as a discrete transfer function from e = r - y to u (b = c = 1, no
        saturation, dead zone or feedforward), for the linear loop analysis."""
        h = self.sample_time_s
        fi, fd = ([1.0, -1.0] if self.ki > 0 else [1.0]), ([1.0, -self._ad] if self.kd > 0 else [1.0])
        den = np.polymul(fi, fd)
        num = self.kp * den
        if self.ki > 0:
            num = np.polyadd(num, self.ki * h * np.asarray(fd))
        if self.kd > 0:
            num = np.polyadd(num, self._bd * np.polymul([1.0, -1.0], fi))
        return control.tf(num, den, h)

    def measurement_law(self) -> control.StateSpace:
        """The law as a discrete system at ``sample_time_s``: inputs ``(reference_m, stroke_m,
        pressure_1_Pa, pressure_2_Pa)`` (the pressures unused), output the command [V] before
        the dead-zone inverse, the saturation and the feedforward (anti-windup inactive).

        States ``[I, q]``: the integral I [V] and q = D - bd (c r - y) [V], the filtered
        derivative less its direct term, so that

            u = kp (b r - y) + I + q + bd (c r - y)
            I+ = I + ki h (r - y),    q+ = ad q + bd (ad - 1) (c r - y).

        The zero initial state is the controller's start at r = y = 0 (its first-sample
        initialisation sets I = kp (1 - b) r and q = -bd (c r - y)).
        """
        h, b, c = self.sample_time_s, self.setpoint_weight_b, self.setpoint_weight_c
        a_rows, b_rows, c_row = [], [], []
        if self.ki > 0:
            a_rows.append(1.0); b_rows.append([self.ki * h, -self.ki * h, 0.0, 0.0])  # noqa: E702
            c_row.append(1.0)
        if self.kd > 0:
            g = self._bd * (self._ad - 1.0)
            a_rows.append(self._ad); b_rows.append([g * c, -g, 0.0, 0.0]); c_row.append(1.0)  # noqa: E702
        n = len(a_rows)
        d = [[self.kp * b + self._bd * c, -(self.kp + self._bd), 0.0, 0.0]]
        return control.ss(np.diag(a_rows).reshape(n, n), np.array(b_rows).reshape(n, 4),
                          np.array(c_row).reshape(1, n), d, h, name=f"{self.describe()['controller']}_law",
                          inputs=["reference_m", "stroke_m", "pressure_1_Pa", "pressure_2_Pa"],
                          outputs=["command_V"])

    def describe(self) -> dict[str, Any]:
        d = super().describe()
        d.update(controller="pi" if self.kd == 0 else "pid", kp_V_per_m=self.kp, ki_V_per_m_s=self.ki,
                 kd_V_s_per_m=self.kd,
                 integral_time_s=finite_or_none(self.integral_time_s), derivative_time_s=finite_or_none(self.derivative_time_s),
                 derivative_filter_time_s=self.derivative_filter_time_s,
                 setpoint_weight_b=self.setpoint_weight_b, setpoint_weight_c=self.setpoint_weight_c,
                 anti_windup=self.anti_windup, tracking_time_s=self.tracking_time_s,
                 dead_zone_V=None if self.dead_zone is None else self.dead_zone.width_V,
                 feedforward_V=self.feedforward)
        if self.tuning_ is not None:
            d["tuning"] = self.tuning_.as_dict()
        return d


def PI(kp: float, ki: float, **kwargs: Any) -> PID:  # noqa: N802 (reads as the controller's name)
    """A PI: :class:`PID` with gains ``kp`` [V/m], ``ki`` [V/(m s)] and kd = 0 (same keywords)."""
    if "kd" in kwargs:
        raise TypeError("PI: unrecognized keyword(s): kd (use PID)")
    return PID(kp, ki, 0.0, **kwargs)


# ------------------------------------------------------------------ margins
