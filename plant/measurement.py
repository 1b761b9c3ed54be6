"""The stand's measurement chain: sensor noise, the position encoder's quantum and the DAC.

What the stand records of a true (simulated) signal: pressures, force and position carry
Gaussian white noise with the sigma of :class:`~tlw.plant.params.Stand`; positions are then
rounded to the quantum of the photo-optical converter (0.5 um in the paper), pressures
and force to the recorded resolution of their ADC channels; the command and the time pass
unchanged. The valve command itself goes out through a DAC,
:func:`quantise_command`: saturated to the command range, then rounded to the DAC step.

>>> stand = Stand(sample_rate_Hz=1000.0, position_quantum_m=0.5e-6, position_noise_m=0.2e-6,
...               pressure_noise_Pa=1e4, force_noise_N=5.0, pressure_quantum_Pa=100.0,
...               force_quantum_N=0.1, command_quantum_V=20 / 4096)
>>> chain = MeasurementChain.from_stand(stand)
>>> true = {"time_s": np.arange(3) * 1e-3, "stroke_m": np.full(3, 0.60012345)}
>>> rec = chain.measure(true, seed=0)
>>> rec["time_s"].tolist()
[0.0, 0.001, 0.002]
>>> bool(np.all(np.abs(rec["stroke_m"] - 0.60012345) < 1.5e-6))
True
>>> quantise_command([12.0, 0.003, -3.0], quantum_V=20 / 4096, command_max_V=10.0).tolist()
[10.0, 0.0048828125, -2.998046875]
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .errors import ParameterError, SignalError
from .params import Stand
from .validate import finite_array, positive

__all__ = ["quantise", "quantise_command", "MeasurementChain", "PASS_THROUGH", "POSITIONS",
           "PRESSURE_SUFFIX", "FORCE", "ENCODER_STREAM", "noise_stream"]

#: Channels recorded exactly as given.
PASS_THROUGH: tuple[str, ...] = ("time_s", "command_V")
#: Channels read from the one position encoder (``piston_position_m = stroke_m - const``).
POSITIONS: tuple[str, ...] = ("stroke_m", "piston_position_m")
#: Every channel whose name ends in this is a pressure transducer.
PRESSURE_SUFFIX = "_Pa"
#: The load-cell channel.
FORCE = "force_N"

ENCODER_STREAM = "position encoder"  # the noise stream the position channels share


def quantise(x: Any, quantum: float) -> np.ndarray:
    """Round to the nearest multiple of ``quantum`` (ties to even), as an encoder or ADC does.

    Parameters
    ----------
    x : array_like
        Values [any unit], finite.
    quantum : float
        Step [same unit], positive.

    Returns
    -------
    ndarray
        ``quantum * round(x / quantum)``, the shape of ``x``; ``|result - x| <= quantum / 2``.

    >>> quantise(np.array([0.24e-6, 0.26e-6, -1.1e-6]), 0.5e-6)
    array([ 0.e+00,  5.e-07, -1.e-06])
    """
    q = positive("quantum", quantum)
    return _short_decimals(q * np.round(finite_array("x", x, error=SignalError) / q), q)


def _short_decimals(values: np.ndarray, quantum: float) -> np.ndarray:
    """Round multiples of a quantum with a short decimal form (0.5e-6, 0.1, 100, 20/4096) to
    the nearest double of their decimal value, a change below 1e-9 of the quantum, so that
    files print them short (k * 0.1 is often 0.30000000000000004 otherwise)."""
    for decimals in range(0, 16):
        scaled = quantum * 10.0 ** decimals
        if abs(scaled - round(scaled)) <= 1e-9 * scaled:
            return np.round(values, decimals)
    return values


def quantise_command(u_V: Any, quantum_V: float, command_max_V: float) -> np.ndarray:
    """What a DAC outputs for the command ``u_V``: saturated to +-``command_max_V``, rounded
    to a multiple of ``quantum_V``.

    The output codes are the integers in ``[-K, K]``, ``K = floor(command_max_V / quantum_V)``,
    so the output never leaves the range even if the range is not a multiple of the step
    (a symmetric DAC; a 12-bit two's-complement DAC over +-10 V also lacks the code +2048).

    Parameters
    ----------
    u_V : array_like
        Command [V], finite.
    quantum_V : float
        DAC step [V], positive, below ``command_max_V`` (``Stand.command_quantum_V``).
    command_max_V : float
        Command range +-[V], positive (``Valve.command_max_V``).

    Returns
    -------
    ndarray
        The DAC output [V], the shape of ``u_V``.

    >>> quantise_command([-11.0, 0.01, 11.0], quantum_V=0.25, command_max_V=10.0).tolist()
    [-10.0, 0.0, 10.0]
    """
    q = positive("quantum_V", quantum_V)
    cmax = positive("command_max_V", command_max_V)
    if not q < cmax:
        raise ParameterError(f"quantum_V: expected below command_max_V = {cmax} V, got {q} V")
    k_max = math.floor(cmax / q * (1 + 1e-12))
    return _short_decimals(q * np.clip(np.round(finite_array("u_V", u_V, error=SignalError) / q), -k_max, k_max), q)


def noise_stream(seed: int, name: str, n: int, sigma: float) -> np.ndarray:
    """``sigma`` times the n-sample noise of one stream: a child of ``SeedSequence(seed)`` whose
    spawn key is the CRC-32 of the channel (or stream) name, so that a channel's noise does not
    depend on which other channels are measured or on their order. The closed loop draws its
    noise here too, so a noise-on run records what the chain would."""
    if sigma == 0.0:
        return np.zeros(n)
    key = zlib.crc32(name.encode("utf-8"))
    return sigma * np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(key,))).standard_normal(n)


@dataclass(frozen=True)
class MeasurementChain:
    """Noise and quantisation of the stand's sensors (Sec. 4, Fig. 7 of the paper).

    Build with :meth:`from_stand`. The chain knows these channels by name, each an array of
    shape ``(n,)`` over the same n samples:

    ``time_s``, ``command_V``
        Recorded unchanged.
    ``stroke_m``, ``piston_position_m``
        The photo-optical converter: plus Gaussian noise of ``position_noise_m``, then rounded
        to ``position_quantum_m``. Both come from one encoder, so both get the same noise
        realisation (if the constant between them is a multiple of the quantum the recorded
        channels differ by exactly that constant).
    names ending in ``_Pa`` (``supply_pressure_Pa``, ``pressure_1_Pa``, ``pressure_2_Pa``, ...)
        Pressure transducers: plus Gaussian noise of ``pressure_noise_Pa``, then rounded to
        the ADC's ``pressure_quantum_Pa`` (if given).
    ``force_N``
        The load cell: plus Gaussian noise of ``force_noise_N``, then rounded to
        ``force_quantum_N`` (if given).

    Attributes
    ----------
    position_quantum_m : float
        Encoder resolution [m], positive.
    position_noise_m : float
        Encoder noise, 1 sigma [m], >= 0.
    pressure_noise_Pa : float
        Pressure noise, 1 sigma [Pa], >= 0.
    force_noise_N : float
        Force noise, 1 sigma [N], >= 0.
    pressure_quantum_Pa, force_quantum_N : float or None
        Resolution of the pressure and force channels [Pa], [N]; None records them unrounded.
    """

    position_quantum_m: float
    position_noise_m: float
    pressure_noise_Pa: float
    force_noise_N: float
    pressure_quantum_Pa: float | None = None
    force_quantum_N: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position_quantum_m",
                           positive("position_quantum_m", self.position_quantum_m))
        for name in ("position_noise_m", "pressure_noise_Pa", "force_noise_N"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(
                    value, (int, float, np.integer, np.floating)) \
                    or not (math.isfinite(float(value)) and float(value) >= 0):
                raise ParameterError(f"{name}: expected a non-negative finite number, "
                                     f"got {value!r}")
            object.__setattr__(self, name, float(value))
        for name in ("pressure_quantum_Pa", "force_quantum_N"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, positive(name, getattr(self, name)))

    @classmethod
    def from_stand(cls, stand: Stand) -> "MeasurementChain":
        """The chain of ``stand``, a validated :class:`~tlw.plant.params.Stand` section."""
        needed = ("position_quantum_m", "position_noise_m", "pressure_noise_Pa", "force_noise_N")
        missing = [name for name in needed if not hasattr(stand, name)]
        if missing:
            raise ParameterError(f"stand: expected a Stand with {list(needed)}, got a "
                                 f"{type(stand).__name__} without {missing}")
        return cls(position_quantum_m=stand.position_quantum_m,
                   position_noise_m=stand.position_noise_m,
                   pressure_noise_Pa=stand.pressure_noise_Pa, force_noise_N=stand.force_noise_N,
                   pressure_quantum_Pa=getattr(stand, "pressure_quantum_Pa", None),
                   force_quantum_N=getattr(stand, "force_quantum_N", None))

    def _sigma(self, name: str) -> tuple[str, float] | None:
        """(noise stream, sigma) of a channel; None for pass-through; raise if unknown."""
        if name in PASS_THROUGH:
            return None
        if name in POSITIONS:
            return ENCODER_STREAM, self.position_noise_m
        if name == FORCE:
            return name, self.force_noise_N
        if name.endswith(PRESSURE_SUFFIX):
            return name, self.pressure_noise_Pa
        raise SignalError(
            f"channel {name!r}: expected one of {list(PASS_THROUGH + POSITIONS) + [FORCE]} or a "
            f"pressure ending in {PRESSURE_SUFFIX!r}")

    def measure(self, channels: Mapping[str, Any], seed: int) -> dict[str, np.ndarray]:
        """What the stand records of the true sampled ``channels``.

        Parameters
        ----------
        channels : mapping of str to array_like, each of shape (n,)
            True signals by channel name (see the class docstring), in their units.
        seed : int
            Seed (>= 0) of the noise; each noise stream is a child of
            ``np.random.SeedSequence(seed)`` keyed by its channel name (the two position
            channels share the encoder's stream). Same seed, same record.

        Returns
        -------
        dict of str to ndarray, each of shape (n,)
            The recorded channels, in the input's order, as new read-only arrays.
        """
        if not isinstance(channels, Mapping):
            raise SignalError(f"channels: expected a mapping of name to array, "
                              f"got {type(channels).__name__}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise SignalError(f"seed: expected a non-negative integer, got {seed!r}")
        plan = {name: self._sigma(name) for name in channels}
        arrays = {name: finite_array(name, x, error=SignalError) for name, x in channels.items()}
        n = None
        for name, a in arrays.items():
            if a.ndim != 1 or (n is not None and a.shape[0] != n):
                want = "n" if n is None else n
                raise SignalError(f"channel {name!r}: expected shape ({want},) like the other "
                                  f"channels, got {a.shape}")
            n = a.shape[0]
        noise: dict[str, np.ndarray] = {}
        recorded = {}
        for name, a in arrays.items():
            if plan[name] is None:
                out = a.copy()
            else:
                stream, sigma = plan[name]
                if stream not in noise:
                    noise[stream] = noise_stream(int(seed), stream, a.shape[0], sigma)
                out = a + noise[stream]
                if name in POSITIONS:
                    out = quantise(out, self.position_quantum_m)
                elif name == FORCE and self.force_quantum_N is not None:
                    out = quantise(out, self.force_quantum_N)
                elif name.endswith(PRESSURE_SUFFIX) and self.pressure_quantum_Pa is not None:
                    out = quantise(out, self.pressure_quantum_Pa)
            out.setflags(write=False)
            recorded[name] = out
        return recorded
