"""Low-crest-factor multisines: the crest factor and the phase optimisers that lower it.

Used by :func:`tlw.plant.signals.multisine`; kept apart because the optimisation (iterative
clipping, then L_p minimisation) is an idea of its own.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

from .errors import SignalError

__all__ = ["crest_factor", "cosines", "clip_phases", "lp_phases"]


def crest_factor(x: np.ndarray) -> float:
    """Peak over root-mean-square value, ``max|x| / sqrt(mean(x**2))`` [-].

    Subtract an offset first if the crest factor about it is meant. A sine has sqrt(2).

    >>> round(crest_factor(np.sin(2 * np.pi * np.arange(100) / 100)), 6)
    1.414214
    """
    x = np.asarray(x, dtype=float)
    rms = math.sqrt(float(np.mean(x ** 2))) if x.size else 0.0
    if x.ndim != 1 or not rms > 0:
        raise SignalError(f"x: expected a non-zero 1-D signal, got shape {x.shape}, rms {rms}")
    return float(np.max(np.abs(x)) / rms)



def cosines(n: int, lines: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """``sum_k cos(2 pi lines_k m / n + phases_k)`` for m = 0..n-1, exactly band-limited.

    ``n`` is the number of samples, ``lines`` the excited FFT bins (k,) and ``phases`` their
    phases (k,) [rad].
    """
    spectrum = np.zeros(n // 2 + 1, dtype=complex)
    spectrum[lines] = 0.5 * n * np.exp(1j * phases)
    return np.fft.irfft(spectrum, n)


def clip_phases(n: int, lines: np.ndarray, phases: np.ndarray, iterations: int = 100,
                 level: float = 0.9) -> np.ndarray:
    """Iterative clipping (Van der Ouderaa, Schoukens & Renneboog, IEEE Trans. Instrum. Meas.
    37(1), 1988): clip the signal at ``level`` times its peak, keep the phases of the clipped
    signal's spectrum at the excited lines and restore the amplitudes; return the best phases.

    ``n`` samples, excited FFT bins ``lines``, starting ``phases`` [rad], ``iterations`` of
    clipping."""
    best, best_cf = phases, np.inf
    for _ in range(iterations):
        x = cosines(n, lines, phases)
        peak = np.max(np.abs(x))
        cf = peak / math.sqrt(0.5 * lines.size)
        if cf < best_cf:
            best, best_cf = phases, cf
        phases = np.angle(np.fft.rfft(np.clip(x, -level * peak, level * peak))[lines])
    return best


def lp_phases(n: int, lines: np.ndarray, phases: np.ndarray,
               orders: tuple[int, ...] = (8, 32, 128, 512), max_iter: int = 60) -> np.ndarray:
    """Guillaume et al. (IEEE Trans. Instrum. Meas. 40(6), 1991): minimise the L_p norm of the
    signal for increasing p, approaching the L_inf norm (the peak), by quasi-Newton (L-BFGS)
    with the analytic gradient computed by one FFT.

    ``n`` samples, excited FFT bins ``lines``, starting ``phases`` [rad]; ``orders`` are the
    increasing norms p, ``max_iter`` the L-BFGS iterations per order."""
    rms = math.sqrt(0.5 * lines.size)

    for p in orders:
        def cost(ph: np.ndarray, p: int = p) -> tuple[float, np.ndarray]:
            y = cosines(n, lines, ph) / rms
            top = np.max(np.abs(y))
            r = np.abs(y) / top
            mean_rp = float(np.mean(r ** p))
            value = math.log(top) + math.log(mean_rp) / p            # log ||y||_p
            w = r ** (p - 1) * np.sign(y) / (top * n * mean_rp * rms)  # d value / d x
            grad = np.real(1j * np.exp(1j * ph) * np.conj(np.fft.rfft(w)[lines]))
            return value, grad

        phases = minimize(cost, phases, jac=True, method="L-BFGS-B",
                          options={"maxiter": max_iter}).x
    return phases
