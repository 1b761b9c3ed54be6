"""The measured data sets in ``shared/data/real`` as experiments, on their standard splits.

They enter through the same public path as stand data: a
:class:`~tlw.plant.units.ColumnMapping` read by :func:`tlw.plant.foreign.read_foreign_file`,
then :meth:`Experiment.from_stand`. Nothing is copied into the project.

- ``hydraulic_actuator``: valve opening -> oil pressure of a hydraulic robot-arm actuator
  (Sjoberg et al. 1995), 1024 samples, no sample time or units given; estimation samples
  1-512, validation 513-1024, metric: free-run RMSE on the validation half.
- ``robot_arm``: reaction torque -> arm acceleration of a flexible robot arm (DaISy 96-009),
  1024 samples, no sample time given; first half / second half, simulation fit %.
- ``emps``: electro-mechanical positioning system (Janot et al. 2019), 1 kHz, closed loop:
  DATA_EMPS.mat for estimation, DATA_EMPS_PULSES.mat (extra force pulses) for validation.
  :func:`emps_loop` gives the benchmark's controller gains and drive gain,
  :func:`emps_pulses_V` the validation record's pulses and :func:`simulate_emps_loop` the
  benchmark's closed loop around an inverse-dynamics model
  (:func:`tlw.identify.idim.fit_axis_dynamics`); ``EMPS_REFERENCE`` holds the figures the
  benchmark's description publishes.

Where a data set states no sample time the time axis is the sample index (dt = 1 "s"): the
figures of merit do not depend on it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from tlw.plant.foreign import read_foreign_file
from tlw.plant.units import ColumnMapping

from .experiment import Experiment, IdentificationError
from .idim import AxisDynamics

__all__ = ["real_data_root", "hydraulic_actuator", "robot_arm", "emps", "MAPPINGS",
           "EMPS_REFERENCE", "EmpsLoop", "EmpsLoopRun", "emps_loop", "emps_pulses_V",
           "simulate_emps_loop"]

MAPPINGS = {
    "hydraulic_actuator": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "s"], "u": ["valve_opening_au", "au"], "p": ["oil_pressure_au", "au"]}}),
    "robot_arm": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "s"], "1": ["reaction_torque_au", "au"], "2": ["arm_acceleration_au", "au"]}}),
    # EMPS: t is stored with float32-like jitter (1e-5 relative); Ts = 1 ms per its README.
    "emps": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "ms"], "vir": ["command_V", "V"], "qm": ["position_m", "m"],
        "qg": ["reference_position_m", "m"]}}),
    # The validation record's pulses, stored as ``pulses_N`` ("given in N") with values {0, 5}:
    # the record's vir jumps by 5.07 V when they are on (the controller law alone explains vir
    # to 0.005 V otherwise), so they are volts added to the controller output, 176 N at the
    # drive. Simulink_EMPS_Rigide_Pulse.slx adds them there too.
    "emps_pulses": ColumnMapping.from_dict({"columns": {
        "@sample": ["time_s", "ms"], "pulses_N": ["pulse_V", "V"], "qm": ["position_m", "m"]}}),
}

# Published in the description (Janot, Gautier & Brunot 2019) and its Script_IDIM_LS*.m:
# IDIM-LS on DATA_EMPS, force relative error 100 ||F - F_model|| / ||F|| on DATA_EMPS and in
# cross-test on DATA_EMPS_PULSES, and the position relative error of its Simulink closed loop.
EMPS_REFERENCE = {
    "mass_kg": 95.1089, "viscous_friction_N_s_per_m": 203.5034, "coulomb_friction_N": 20.3935,
    "force_offset_N": -3.1648, "force_relative_error_percent": 4.08,
    "force_relative_error_cross_test_percent": 5.98, "closed_loop_position_relative_error_percent": 0.0080,
}


def real_data_root() -> Path:
    """``$TLW_REAL_DATA`` or ``shared/data/real`` beside the project's folder."""
    env = os.environ.get("TLW_REAL_DATA")
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / "shared" / "data" / "real"
        if candidate.is_dir():
            return candidate
    raise IdentificationError("real data not found: set TLW_REAL_DATA to the folder with "
                              "hydraulic_actuator/, daisy_robot_arm/ and emps/")


def _load(name: str, relative: str, inputs, outputs, root: Path | None) -> Experiment:
    data = read_foreign_file((root or real_data_root()) / relative, MAPPINGS[name])
    return Experiment.from_stand(data, inputs=inputs, outputs=outputs, name=Path(relative).name)


def hydraulic_actuator(root: Path | None = None) -> tuple[Experiment, Experiment]:
    """(estimation 1-512, validation 513-1024): valve opening -> oil pressure. ``root`` is
    the folder of the data sets (default :func:`real_data_root`)."""
    exp = _load("hydraulic_actuator", "hydraulic_actuator/actuator.mat",
                ("valve_opening_au",), ("oil_pressure_au",), root)
    return exp.split(512)


def robot_arm(root: Path | None = None) -> tuple[Experiment, Experiment]:
    """(estimation 1-512, validation 513-1024): reaction torque -> arm acceleration. ``root``
    is the folder of the data sets (default :func:`real_data_root`)."""
    exp = _load("robot_arm", "daisy_robot_arm/robot_arm.dat",
                ("reaction_torque_au",), ("arm_acceleration_au",), root)
    return exp.split(512)


def emps(root: Path | None = None, *, inputs=("reference_position_m",),
         outputs=("position_m",)) -> tuple[Experiment, Experiment]:
    """(DATA_EMPS, DATA_EMPS_PULSES). Default signals: the closed loop from the reference to
    the measured position; ``inputs=("command_V",)`` gives the drive command instead, and
    ``outputs`` chooses the output columns. ``root`` is the folder of the data sets (default
    :func:`real_data_root`)."""
    return (_load("emps", "emps/DATA_EMPS.mat", inputs, outputs, root),
            _load("emps", "emps/DATA_EMPS_PULSES.mat", inputs, outputs, root))


@dataclass(frozen=True)
class EmpsLoop:
    """The EMPS controller and drive (its description's control law), SI units.

    ``nu = kp kv (q_r - q) - kv dq_f``, with ``dq_f`` the difference over one sample of
    ``q_f(k) = (q(k) + q(k-1)) / 2``; the drive command is ``vir = nu + pulse`` limited to
    +-``command_limit_V`` and the force ``gtau vir``.

    Attributes
    ----------
    position_gain_per_s : float
        Position gain kp [1/s].
    velocity_gain_V_s_per_m : float
        Velocity gain kv [V s/m].
    drive_gain_N_per_V : float
        Drive gain gtau [N/V].
    command_limit_V : float
        Limit of the drive command [V].
    """

    position_gain_per_s: float        # kp
    velocity_gain_V_s_per_m: float    # kv
    drive_gain_N_per_V: float         # gtau
    command_limit_V: float = 10.0     # viradm of the benchmark's simulation

    def __post_init__(self):
        for name in ("position_gain_per_s", "velocity_gain_V_s_per_m", "drive_gain_N_per_V", "command_limit_V"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise IdentificationError(f"EmpsLoop: {name}: expected a positive number, got {value!r}")

    def command_V(self, reference_m, position_m, dt_s: float, pulse_V=0.0) -> np.ndarray:
        """The drive command (n,) [V] the law gives for the recorded reference ``reference_m``
        and position ``position_m`` (n,) [m] sampled every ``dt_s`` [s], with the pulses
        ``pulse_V`` [V] (scalar or (n,)) added."""
        q = np.asarray(position_m, dtype=float).reshape(-1)
        q_f = 0.5 * (q + np.r_[q[0], q[:-1]])
        dq_f = np.r_[0.0, np.diff(q_f)] / dt_s
        nu = self.velocity_gain_V_s_per_m * (
            self.position_gain_per_s * (np.asarray(reference_m, dtype=float).reshape(-1) - q) - dq_f)
        return np.clip(nu + pulse_V, -self.command_limit_V, self.command_limit_V)


@dataclass(frozen=True)
class EmpsLoopRun:
    """A simulated EMPS run: time-first arrays (n,) of ``position_m`` [m], ``velocity_m_per_s``
    [m/s] and ``command_V`` [V]."""

    position_m: np.ndarray
    velocity_m_per_s: np.ndarray
    command_V: np.ndarray


def emps_loop(root: Path | None = None) -> EmpsLoop:
    """The gains stored in DATA_EMPS.mat (``kp``, ``kv``, ``gtau``: scalars, read directly) in
    the folder ``root`` (default :func:`real_data_root`)."""
    raw = scipy.io.loadmat((root or real_data_root()) / "emps" / "DATA_EMPS.mat")
    try:
        kp, kv, gtau = (float(np.asarray(raw[k]).squeeze()) for k in ("kp", "kv", "gtau"))
    except KeyError as exc:
        raise IdentificationError(f"DATA_EMPS.mat: expected the scalars kp, kv and gtau, {exc} is missing") from None
    return EmpsLoop(kp, kv, gtau)


def emps_pulses_V(root: Path | None = None) -> np.ndarray:
    """The pulses (n,) [V] added to the controller output in DATA_EMPS_PULSES.mat in the folder
    ``root`` (default :func:`real_data_root`)."""
    return _load("emps_pulses", "emps/DATA_EMPS_PULSES.mat", ("pulse_V",), ("position_m",), root).u[:, 0].copy()


def simulate_emps_loop(dynamics: AxisDynamics, loop: EmpsLoop, reference_m, dt_s: float, *,
                       pulse_V=None, position0_m: float = 0.0, substeps: int = 10) -> EmpsLoopRun:
    """The benchmark's closed loop around the rigid axis ``M a = gtau vir - F_v v - F_c sign v - F_0``.

    The controller samples the position every ``dt_s`` and its command is held over the sample
    (the record's vir(k) follows from qm(k) with no delay). The axis is integrated with
    ``substeps`` steps per sample; Coulomb friction sticks (v = 0) while the drive force less
    the offset is within +-F_c, so no smoothing of sign(v) is needed.

    Parameters
    ----------
    dynamics : AxisDynamics
    loop : EmpsLoop
    reference_m : array_like (n,)
        Reference position [m] at the samples.
    dt_s : float
        Controller sample time [s].
    pulse_V : array_like (n,), optional
        Voltage added to the controller output before the command limit [V].
    position0_m : float
        Initial position [m]; the axis starts at rest.
    substeps : int
        Integration steps per sample (>= 1).
    """
    qr = np.asarray(reference_m, dtype=float).reshape(-1)
    n = qr.size
    pulses = np.zeros(n) if pulse_V is None else np.asarray(pulse_V, dtype=float).reshape(-1)
    if pulses.shape != qr.shape or n < 2:
        raise IdentificationError(f"simulate_emps_loop: expected reference and pulses of equal length >= 2, "
                                  f"got {n} and {pulses.size}")
    bad_substeps = isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1
    if not (np.isfinite(dt_s) and dt_s > 0) or bad_substeps:
        raise IdentificationError(f"simulate_emps_loop: expected dt_s > 0 and an integer substeps >= 1, "
                                  f"got {dt_s!r} and {substeps!r}")
    m, fv, fc, f0 = (float(x) for x in dynamics.parameters)
    kp, kv, gtau, limit = (loop.position_gain_per_s, loop.velocity_gain_V_s_per_m,
                           loop.drive_gain_N_per_V, loop.command_limit_V)
    h = dt_s / int(substeps)
    q, vel, cmd = np.empty(n), np.empty(n), np.zeros(n)
    x, v = float(position0_m), 0.0
    q_prev, qf_prev = x, x
    for k in range(n):
        q[k], vel[k] = x, v
        qf = 0.5 * (x + q_prev)
        nu = kv * (kp * (qr[k] - x) - (qf - qf_prev) / dt_s)
        q_prev, qf_prev = x, qf
        cmd[k] = min(max(nu + pulses[k], -limit), limit)
        drive = gtau * cmd[k] - f0
        if k == n - 1:
            break
        for _ in range(int(substeps)):
            if v == 0.0 and abs(drive) <= fc:
                continue                                    # stuck
            s = np.sign(v) if v != 0.0 else np.sign(drive)
            v_new = v + h * (drive - fv * v - fc * s) / m
            if v * v_new < 0.0 and abs(drive) <= fc:
                v_new = 0.0                                 # comes to rest within the step
            x += 0.5 * h * (v + v_new)
            v = v_new
    return EmpsLoopRun(q, vel, cmd)
