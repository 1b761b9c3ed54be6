"""An FMI 2.0 model-exchange FMU advanced over one sample by an integrator of the workbench's.

A model-exchange FMU offers its derivatives, not a solver: :class:`ModelExchangeStepper`
integrates it from sample to sample with the inputs held (zero-order hold), the way fmpy's
``simulateFMU`` drives model exchange:

- after initialisation, the event iteration (``fmi2NewDiscreteStates`` until no new discrete
  states are needed) and ``fmi2EnterContinuousTimeMode``;
- over each sample, integration to the sample's end or to the next time event the FMU
  announced, whichever comes first; a state event (an event indicator changing sign) stops the
  integration at the root; after every integrator step ``fmi2CompletedIntegratorStep`` (unless
  the FMU declares it not needed), which may ask for an event;
- at an event, ``fmi2EnterEventMode``, the event iteration, ``fmi2EnterContinuousTimeMode`` and
  a restart of the integrator from the FMU's states; the integrator restarts as well when the
  held inputs change, since the right-hand side jumps there.

The integrator is SUNDIALS CVode through fmpy's wrapper (:class:`fmpy.sundials.CVodeSolver`:
BDF, dense Newton, root finding on the event indicators; relative tolerance ``rtol``, absolute
``rtol`` times each state's nominal value). Where fmpy's SUNDIALS libraries cannot be loaded,
classic RK4 with :data:`RK4_SUBSTEPS` fixed sub-steps per sample takes its place: a state event
is then found by an indicator's change of sign at the end of a sub-step (located to within one
sub-step, as fmpy's fixed-step solver does), and ``rtol`` is not used.
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

__all__ = ["RK4_SUBSTEPS", "SOLVERS", "MeFailure", "cvode_available", "ModelExchangeStepper"]

#: Fixed RK4 sub-steps per sample when CVode is not available (or asked for by name).
RK4_SUBSTEPS = 50
#: The integrators: "cvode", "rk4"; "auto" picks CVode where it loads.
SOLVERS = ("auto", "cvode", "rk4")
#: Event iterations allowed at one instant before the FMU is given up.
_MAX_EVENT_ITERATIONS = 100
#: Events allowed within one sample (a chattering model is given up).
_MAX_EVENTS_PER_SAMPLE = 1000


class MeFailure(RuntimeError):
    """The model-exchange run cannot go on (the FMU asked to terminate, or the solver failed)."""


def cvode_available() -> bool:
    """Whether fmpy's SUNDIALS (CVode) libraries load on this platform."""
    try:
        import fmpy.sundials  # noqa: F401  (loads the SUNDIALS libraries, checks their version)
    except Exception:
        # Missing binaries raise OSError or ImportError; a wrong SUNDIALS version raises
        # fmpy's bare Exception, so nothing narrower catches all three.
        return False
    return True


def _close(a: float, b: float) -> bool:
    return math.isfinite(a) and abs(a - b) <= 1e-12 * max(1.0, abs(a), abs(b))


class _HeldInputs:
    """CVodeSolver asks its input object to apply the inputs at each root-function call: the
    workbench's inputs are held over the sample and set by the plant, so there is nothing to do."""

    def apply(self, time, continuous=True, discrete=True, after_event=False):
        return None


class _Rk4:
    """Classic RK4 with fixed sub-steps, the interface of fmpy's solvers (``step``, ``reset``)."""

    def __init__(self, fmu, nx: int, nz: int, substeps_per_s: float) -> None:
        self.fmu, self.nx, self.nz, self.substeps_per_s = fmu, nx, nz, substeps_per_s
        self.x, self.w, self.z = np.zeros(nx), np.zeros(nx), np.zeros(nz)
        self.k = np.zeros((4, nx))
        self._px = self.x.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._pw = self.w.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._pz = self.z.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        self._pk = [self.k[i].ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for i in range(4)]
        if nz:
            fmu.getEventIndicators(self._pz, nz)

    def _deriv(self, t: float, x: np.ndarray, i: int) -> None:
        self.w[:] = x
        self.fmu.setTime(t)
        self.fmu.setContinuousStates(self._pw, self.nx)
        self.fmu.getDerivatives(self._pk[i], self.nx)

    def step(self, t: float, t_next: float):
        n = max(int(math.ceil(self.substeps_per_s * (t_next - t) - 1e-9)), 1)
        h = (t_next - t) / n
        if self.nx:
            self.fmu.getContinuousStates(self._px, self.nx)
        k = self.k
        for j in range(n):
            t0 = t + j * h
            if self.nx:
                x = self.x.copy()
                self._deriv(t0, x, 0)
                self._deriv(t0 + 0.5 * h, x + 0.5 * h * k[0], 1)
                self._deriv(t0 + 0.5 * h, x + 0.5 * h * k[1], 2)
                self._deriv(t0 + h, x + h * k[2], 3)
                self.x[:] = x + h / 6.0 * (k[0] + 2.0 * k[1] + 2.0 * k[2] + k[3])
                self.fmu.setContinuousStates(self._px, self.nx)
            t_end = t_next if j == n - 1 else t0 + h
            self.fmu.setTime(t_end)
            if self.nz:
                before = self.z.copy()
                self.fmu.getEventIndicators(self._pz, self.nz)
                crossed = ((before < 0) & (self.z >= 0)) | ((before > 0) & (self.z <= 0))
                if crossed.any():
                    return True, crossed.astype(np.int32), t_end
        return False, np.zeros(self.nz, dtype=np.int32), t_next

    def reset(self, time: float) -> None:
        if self.nz:
            self.fmu.getEventIndicators(self._pz, self.nz)


class ModelExchangeStepper:
    """Integrates an instantiated ``fmpy.fmi2.FMU2Model`` over the samples of a run.

    Parameters
    ----------
    fmu : fmpy.fmi2.FMU2Model
        The instance, initialised (after ``fmi2ExitInitializationMode``) when :meth:`start`
        is called.
    model_description : fmpy ModelDescription
    rtol : float
        CVode's relative tolerance (absolute: ``rtol`` times each state's nominal value).
    solver : {"cvode", "rk4"}
    """

    def __init__(self, fmu, model_description, rtol: float, solver: str) -> None:
        self.fmu = fmu
        self.nx = model_description.numberOfContinuousStates
        self.nz = model_description.numberOfEventIndicators
        self.needs_completed_step = model_description.modelExchange.needsCompletedIntegratorStep
        self.rtol = rtol
        self.solver_name = solver
        self._solver = None
        self._dt = None
        self.next_event_s = math.inf
        self.n_events = 0

    def start(self, t: float) -> None:
        """The event iteration at the end of initialisation at time ``t`` [s], then
        continuous-time mode."""
        self._event_iteration(t)
        self.fmu.enterContinuousTimeMode()
        self._solver = None

    def _event_iteration(self, t: float) -> None:
        needed, terminate, k = True, False, 0
        while needed and not terminate:
            if k == _MAX_EVENT_ITERATIONS:
                raise MeFailure(f"the event iteration at t = {t:.6g} s did not converge in "
                                f"{_MAX_EVENT_ITERATIONS} fmi2NewDiscreteStates calls")
            needed, terminate, _, _, defined, t_next = self.fmu.newDiscreteStates()
            k += 1
        if terminate:
            raise MeFailure(f"the FMU asked to terminate at t = {t:.6g} s")
        self.next_event_s = t_next if defined else math.inf

    def _make_solver(self, t: float, dt: float):
        if self.solver_name == "rk4":
            return _Rk4(self.fmu, self.nx, self.nz, RK4_SUBSTEPS / dt)
        from fmpy.sundials import CVodeSolver
        f = self.fmu
        return CVodeSolver(nx=self.nx, nz=self.nz, get_x=f.getContinuousStates,
                           set_x=f.setContinuousStates, get_dx=f.getDerivatives,
                           get_z=f.getEventIndicators, get_nominals=f.getNominalsOfContinuousStates,
                           set_time=f.setTime, input=_HeldInputs(), startTime=t, maxStep=dt,
                           relativeTolerance=self.rtol, maxNumSteps=5000)

    def advance(self, t: float, dt: float, inputs_changed: bool) -> None:
        """Integrate from ``t`` to ``t + dt`` [s] with the inputs (already set) held;
        ``inputs_changed``: they differ from the last sample's, so the integrator restarts."""
        if self._solver is None or not _close(dt, self._dt):
            self._solver, self._dt = self._make_solver(t, dt), dt
        elif inputs_changed:
            self._solver.reset(t)
        t_end = t + dt
        for _ in range(_MAX_EVENTS_PER_SAMPLE):
            if _close(t, t_end):
                break
            t_next = t_end
            time_event = self.next_event_s < t_end or _close(self.next_event_s, t_end)
            if time_event:
                t_next = max(self.next_event_s, t)
            if _close(t_next, t):
                state_event = False
            else:
                try:
                    state_event, _, t = self._solver.step(t, t_next)
                except RuntimeError as exc:        # CVode's failure, with its message
                    raise MeFailure(str(exc).splitlines()[0]) from None
            self.fmu.setTime(t)
            step_event = False
            if self.needs_completed_step:
                step_event, terminate = self.fmu.completedIntegratorStep()
                if terminate:
                    raise MeFailure(f"the FMU asked to terminate at t = {t:.6g} s")
            time_event = time_event and _close(t, t_next)
            if time_event or state_event or step_event:
                self.at_event(t)
        else:
            raise MeFailure(f"more than {_MAX_EVENTS_PER_SAMPLE} events between t = "
                            f"{t_end - dt:.6g} s and {t_end:.6g} s")
        self.fmu.setTime(t_end)

    def at_event(self, t: float, action=None) -> None:
        """An event at ``t`` [s]: event mode, ``action()`` if given (to set discrete inputs),
        the event iteration, continuous-time mode again and a restart of the integrator."""
        self.fmu.enterEventMode()
        if action is not None:
            action()
        self._event_iteration(t)
        self.fmu.enterContinuousTimeMode()
        self.n_events += 1
        if self._solver is not None:
            self._solver.reset(t)
