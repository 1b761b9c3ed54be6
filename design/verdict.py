"""The verdict on one closed-loop run, read from its trajectory: did the loop do its job?

A positioning loop has done its job when the stroke has come to rest at the reference. The
verdict says whether it has, and if not, how it failed, from the recorded trajectory alone
(time, reference, stroke, command), so that anyone can recompute it from the run's CSV:

============= =====================================================================
status        meaning
============= =====================================================================
settled       within the settling band about the REFERENCE for the last ``hold_s``,
              no oscillation above ``limit_cycle_pp_m`` there
limit_cycle   the tail oscillates: peak-to-peak above ``limit_cycle_pp_m`` with at
              least two periods in the tail window, still swinging in its last third
              (amplitude and frequency given)
end_stop      the stroke reached an end of its range (penalty contact of the stops)
diverged      non-finite values, or an error larger than ``diverged_factor`` steps
not_settled   none of the above, still outside the band (or drifting) at the end
============= =====================================================================

Beside the status: the fraction of the time the command sat at its limit, command chatter
(sign changes per second of the command's large increments, ``|du| > chatter_step_fraction``
of the limit, 2 V on the 10 V valve: a command flipping between its limits counts; the
dither of a few tenths of a volt across the dead-zone compensation at rest does not),
the overshoot, rise and settling time against the reference (MATLAB's ``stepinfo(y, t,
yfinal)`` with yfinal = the target), and the offset: the mean error over the hold window of a
settled run. An offset smaller than the position measurement's resolution is flagged as such:
it is below what the stand can see and is not ranked. A run that has not settled has no
settling time and no offset, it has a failure.

The run counts as passed when it settled, its tail command does not chatter and it kept off
the end stops.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from tlw.design.base import DesignError
from tlw.design.closed_loop import SETTLE_RULE, sustained_oscillation
from tlw.design.metrics import step_metrics

__all__ = ["STATUSES", "VerdictSettings", "Verdict", "judge", "judge_arrays", "is_settled"]

STATUSES = ("settled", "limit_cycle", "end_stop", "diverged", "not_settled")


@dataclass(frozen=True)
class VerdictSettings:
    """Thresholds of the verdict (SI units).

    Attributes
    ----------
    settling_band : half-width of the settling band as a fraction of |step| (stepinfo's 2 %)
    band_floor_m : smallest band [m], so that a tiny step is not judged below the encoder's
        resolution (default 2 counts of the 0.5 um encoder)
    hold_s : how long the stroke must stay in the band at the end of the run [s]
    tail_s, tail_fraction : the tail window in which oscillation and chatter are measured is
        the longer of ``tail_s`` [s] and ``tail_fraction`` of the run after the step (a slow
        stick-slip hunt of a 40 s run needs a long window to show two periods)
    limit_cycle_pp_m : peak-to-peak stroke in the tail above which a tail that oscillates is a
        limit cycle [m]
    chatter_step_fraction : a command increment counts for chatter above this fraction of the
        command limit
    chatter_max_per_s : tail chatter above this many sign changes per second fails the run
    diverged_factor : an error larger than this many steps (or 1 mm) is divergence
    resolution_m : the position measurement's resolution [m]; offsets below it are reported as
        below resolution
    """

    settling_band: float = 0.02
    band_floor_m: float = 1e-6
    hold_s: float = 0.5
    tail_s: float = 1.0
    tail_fraction: float = 0.25
    limit_cycle_pp_m: float = 10e-6
    chatter_step_fraction: float = 0.2
    chatter_max_per_s: float = 2.0
    diverged_factor: float = 3.0
    resolution_m: float = 0.5e-6

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise DesignError(f"VerdictSettings.{f.name}: expected a positive number, got {v!r}")
        if self.settling_band >= 1 or self.chatter_step_fraction >= 1 or self.tail_fraction > 1:
            raise DesignError("VerdictSettings: settling_band, chatter_step_fraction and "
                              "tail_fraction must be below 1")

    def band_m(self, step_m: float) -> float:
        """The settling band's half-width for a step of ``step_m`` [m]."""
        return max(self.settling_band * abs(step_m), self.band_floor_m)


@dataclass(frozen=True)
class Verdict:
    """What one run did; None where a figure does not exist (e.g. no offset unless settled).

    Attributes
    ----------
    status : one of :data:`STATUSES`
    passed : settled, no tail chatter, no end-stop contact
    failures : one line per failure, empty if passed
    step_m : reference step [m]
    duration_s : the run's length after the step [s]
    overshoot_percent, rise_time_s : against the reference (the target)
    settling_time_s : last exit from the band about the reference, from the step [s]
        (settled runs only)
    offset_m : mean of reference - stroke over the hold window (settled runs only) [m]
    offset_below_resolution : |offset| below the position resolution
    tail_peak_to_peak_m, tail_frequency_Hz : the tail's oscillation (frequency None if it
        does not oscillate)
    max_abs_error_m : the largest |reference - stroke| after the step [m]
    saturated_fraction : fraction of samples after the step with the command at its limit
    chatter_per_s, tail_chatter_per_s : sign changes per second of the command's large
        increments, over the run after the step and over the tail
    end_stop_contact : the stroke reached an end of its range
    stroke_min_m, stroke_max_m : the extremes of the stroke during the run [m]
    """

    status: str
    passed: bool
    failures: tuple[str, ...]
    step_m: float
    duration_s: float
    overshoot_percent: float | None
    rise_time_s: float | None
    settling_time_s: float | None
    offset_m: float | None
    offset_below_resolution: bool | None
    tail_peak_to_peak_m: float | None
    tail_frequency_Hz: float | None
    max_abs_error_m: float | None
    saturated_fraction: float | None
    chatter_per_s: float | None
    tail_chatter_per_s: float | None
    end_stop_contact: bool
    stroke_min_m: float | None
    stroke_max_m: float | None

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["failures"] = list(self.failures)
        return out

    def summary(self) -> str:
        """One line: the status and the figures that explain it."""
        if self.status == "settled":
            off = ("below resolution" if self.offset_below_resolution
                   else f"{1e6 * self.offset_m:.2f} um")
            text = (f"settled in {self.settling_time_s:.3f} s, overshoot "
                    f"{self.overshoot_percent:.2f} %, offset {off}")
        elif self.status == "limit_cycle":
            text = (f"limit cycle {1e6 * self.tail_peak_to_peak_m:.1f} um peak-to-peak at "
                    f"{self.tail_frequency_Hz:.3g} Hz")
        elif self.status == "end_stop":
            text = f"end stop reached (stroke {self.stroke_min_m:.4f}..{self.stroke_max_m:.4f} m)"
        elif self.status == "diverged":
            text = "diverged"
        else:
            text = "not settled" + (f" (tail peak-to-peak {1e6 * self.tail_peak_to_peak_m:.1f} um)"
                                    if self.tail_peak_to_peak_m is not None else "")
        extra = []
        if self.saturated_fraction:
            extra.append(f"saturated {100 * self.saturated_fraction:.1f} % of the time")
        if self.tail_chatter_per_s:
            extra.append(f"command chatter {self.tail_chatter_per_s:.1f}/s in the tail")
        return text + ("; " + ", ".join(extra) if extra else "")


def _none(x) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


def _chatter(u: np.ndarray, duration_s: float, threshold_V: float) -> float:
    """Sign changes per second of the increments of u larger than threshold_V."""
    du = np.diff(u)
    big = du[np.abs(du) > threshold_V]
    if duration_s <= 0 or big.size < 2:
        return 0.0
    return float(np.count_nonzero(np.sign(big[1:]) != np.sign(big[:-1]))) / duration_s


def _oscillation(t: np.ndarray, y: np.ndarray) -> tuple[float, float | None]:
    """Peak-to-peak of y and the frequency of its oscillation about its mean [Hz] (None with
    fewer than four crossings of the mean, i.e. under two periods)."""
    pp = float(np.max(y) - np.min(y))
    d = y - np.mean(y)
    s = np.sign(d)
    s = s[s != 0]
    crossings = int(np.count_nonzero(s[1:] != s[:-1]))
    span = float(t[-1] - t[0])
    if crossings < 4 or span <= 0:
        return pp, None
    return pp, crossings / (2.0 * span)


def is_settled(t: np.ndarray, y: np.ndarray, target_m: float, band_m: float, hold_s: float,
               limit_cycle_pp_m: float) -> bool:
    """True when y (at the times ``t`` [s]) is within band_m of target_m over the last hold_s
    and its peak-to-peak there is at most limit_cycle_pp_m (the runner's stopping rule uses the
    same test)."""
    if t.size < 2 or t[-1] - t[0] < hold_s:
        return False
    k = int(np.searchsorted(t, t[-1] - hold_s))
    w = y[k:]
    return bool(np.all(np.abs(w - target_m) <= band_m) and np.max(w) - np.min(w) <= limit_cycle_pp_m)


def judge_arrays(t, reference_m, stroke_m, command_V, *, step_time_s: float,
                 command_limit_V: float, stroke_range_m: tuple[float, float] | None = None,
                 came_to_rest: bool = False,
                 settings: VerdictSettings = VerdictSettings()) -> Verdict:
    """The verdict on one run from its arrays (time-first, SI units).

    Parameters
    ----------
    t : (n,) sample instants [s]
    reference_m, stroke_m : (n,) reference and stroke [m] (the true stroke in simulation, the
        measured one from a stand record)
    command_V : (n,) applied command [V]
    step_time_s : time of the reference step [s]
    command_limit_V : the command's limit [V]
    stroke_range_m : (min, max) of the stroke's range [m]; the end stops are at its ends
    came_to_rest : the run was stopped by the runner's rule (``Scenario.until_settled``): the
        stroke was at rest at the end, so ringing earlier in the tail is not a limit cycle
    settings : :class:`VerdictSettings`
    """
    t = np.asarray(t, float)
    r = np.asarray(reference_m, float)
    y = np.asarray(stroke_m, float)
    u = np.asarray(command_V, float)
    n = t.size
    if n < 3 or r.shape != (n,) or y.shape != (n,) or u.shape != (n,):
        raise DesignError(f"judge: expected t, reference, stroke and command of one length >= 3, "
                          f"got {t.shape}, {r.shape}, {y.shape}, {u.shape}")
    if not (math.isfinite(command_limit_V) and command_limit_V > 0):
        raise DesignError(f"command_limit_V: expected a positive limit, got {command_limit_V}")
    s = settings
    k0 = int(np.searchsorted(t, step_time_s - 1e-9))
    if k0 >= n - 2:
        raise DesignError(f"step_time_s: expected a time before the end of the run "
                          f"({t[-1]:.6g} s), got {step_time_s}")
    duration = float(t[-1] - t[k0])
    target = float(r[-1])
    step = target - float(r[max(k0 - 1, 0)]) if k0 > 0 else target - float(y[0])
    if step == 0.0:
        step = target - float(y[k0])
    band = s.band_m(step)
    failures: list[str] = []
    finite = bool(np.all(np.isfinite(y)) and np.all(np.isfinite(u)))
    empty = dict(overshoot_percent=None, rise_time_s=None, settling_time_s=None, offset_m=None,
                 offset_below_resolution=None, tail_peak_to_peak_m=None, tail_frequency_Hz=None)
    if not finite:
        return Verdict("diverged", False, ("diverged: non-finite stroke or command",), step,
                       duration, **empty, max_abs_error_m=None, saturated_fraction=None,
                       chatter_per_s=None, tail_chatter_per_s=None, end_stop_contact=False,
                       stroke_min_m=None, stroke_max_m=None)
    ya, ua, ta = y[k0:], u[k0:], t[k0:]
    err = r[k0:] - ya
    max_err = float(np.max(np.abs(err)))
    sat = float(np.mean(np.abs(ua) >= command_limit_V * (1.0 - 1e-9)))
    chat_thr = s.chatter_step_fraction * command_limit_V
    chatter = _chatter(ua, duration, chat_thr)
    tail_s = max(s.tail_s, s.tail_fraction * duration)
    kt = int(np.searchsorted(t, t[-1] - tail_s))
    kt = max(kt, k0)
    tail_chatter = _chatter(u[kt:], float(t[-1] - t[kt]), chat_thr)
    pp, freq = _oscillation(t[kt:], y[kt:])
    contact = False
    if stroke_range_m is not None:
        lo, hi = stroke_range_m
        contact = bool(np.min(y) <= lo or np.max(y) >= hi)
    m = step_metrics(t, y, r, u, step_time_s=float(t[k0]), settling_threshold=band / abs(step)
                     if step else s.settling_band, command_limit_V=command_limit_V)
    settled = is_settled(ta, ya, target, band, s.hold_s, s.limit_cycle_pp_m)
    # An oscillation that persists to the end (the last third of the tail still swings) is a
    # limit cycle even if the stroke happens to be in the band: a stick-slip hunt rests
    # between its slips. Ringing that has died out is not. A slow hunt shows its periods only
    # in a longer window: the runner's sustained-oscillation windows are tried too.
    k3 = kt + 2 * (n - kt) // 3
    persists = not came_to_rest and freq is not None and pp > s.limit_cycle_pp_m and \
        float(np.ptp(y[k3:])) > 0.5 * s.limit_cycle_pp_m
    if not came_to_rest and not persists:
        for w_s in SETTLE_RULE.cycle_windows_holds:
            kw = int(np.searchsorted(t, t[-1] - w_s * SETTLE_RULE.hold_s))
            if kw >= k0 and sustained_oscillation(y[kw:], s.limit_cycle_pp_m,
                                                  SETTLE_RULE.sustained_ratio):
                persists, tail_s = True, float(t[-1] - t[kw])
                pp, freq = _oscillation(t[kw:], y[kw:])
                break
    if max_err > s.diverged_factor * max(abs(step), 1e-3):
        status = "diverged"
    elif contact:
        status = "end_stop"
    elif persists:
        status = "limit_cycle"
    elif settled:
        status = "settled"
    else:
        status = "not_settled"
    offset = below = settling = None
    if status == "settled":
        kh = int(np.searchsorted(t, t[-1] - s.hold_s))
        offset = float(np.mean(r[kh:] - y[kh:]))
        below = abs(offset) < s.resolution_m
        settling = _none(m.settling_time_s)
    if status == "diverged":
        failures.append(f"diverged: error reached {1e3 * max_err:.3g} mm on a "
                        f"{1e3 * abs(step):.3g} mm step")
    if contact:
        failures.append(f"end stop: stroke {np.min(y):.4f}..{np.max(y):.4f} m reached the "
                        f"range {stroke_range_m[0]:.4f}..{stroke_range_m[1]:.4f} m")
    if status == "limit_cycle":
        failures.append(f"limit cycle: {1e6 * pp:.1f} um peak-to-peak at {freq:.3g} Hz in the "
                        f"last {tail_s:.3g} s")
    if status == "not_settled":
        failures.append(f"not settled: outside +-{1e6 * band:.1f} um of the reference at the "
                        f"end of {duration:.3g} s")
    if tail_chatter > s.chatter_max_per_s:
        failures.append(f"command chatter: {tail_chatter:.1f} reversals/s of steps > "
                        f"{chat_thr:.2g} V in the tail")
    passed = status == "settled" and not failures
    return Verdict(status, passed, tuple(failures), float(step), duration,
                   overshoot_percent=_none(m.overshoot_percent), rise_time_s=_none(m.rise_time_s),
                   settling_time_s=settling, offset_m=offset, offset_below_resolution=below,
                   tail_peak_to_peak_m=pp, tail_frequency_Hz=freq, max_abs_error_m=max_err,
                   saturated_fraction=sat, chatter_per_s=chatter, tail_chatter_per_s=tail_chatter,
                   end_stop_contact=contact, stroke_min_m=float(np.min(y)),
                   stroke_max_m=float(np.max(y)))


def judge(result, settings: VerdictSettings = VerdictSettings()) -> Verdict:
    """The verdict on ``result``, a :class:`~tlw.design.runner.ClosedLoopResult` (its true
    stroke), under the thresholds of ``settings``."""
    st = result.settings
    rng = st.get("stroke_range_m")
    if st.get("plant_failure") or result.time_s.size < 3:
        why = st.get("plant_failure") or "the run ended before it began"
        nothing = {f.name: None for f in fields(Verdict)
                   if f.name not in ("status", "passed", "failures", "step_m", "duration_s",
                                     "end_stop_contact")}
        return Verdict("diverged", False, (f"diverged: {why}",),
                       float(result.reference_m[-1] - result.reference_m[0]),
                       float(result.time_s[-1]), end_stop_contact=False, **nothing)
    return judge_arrays(result.time_s, result.reference_m, result.stroke_m, result.command_V,
                        step_time_s=float(st.get("step_time_s", 0.0)),
                        command_limit_V=float(st["command_limit_V"]),
                        stroke_range_m=tuple(rng) if rng is not None else None,
                        came_to_rest=st.get("stopped") == "settled", settings=settings)
