"""Excitation for system identification: log-chirps, 3-2-1-1 and multisines on one actuator at a time.

Every signal is a pure function of time (s) and returns normalised command units (the ``cmd`` topic's
units: +-1 is the model's full throw about trim).  A :class:`Plan` strings manoeuvres together, one
channel at a time, and is what :mod:`heli_lmi_ros.analysis.excitation_flight` adds to a stabilising controller's
command.  Each manoeuvre is zero outside its window and never exceeds its amplitude.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import INPUT_NAMES

#: Default sweep range, rad/s (the issue's 0.3-15 rad/s: phugoid to beyond the rotor-body coupling).
SWEEP_RANGE = (0.3, 15.0)
KINDS = ("chirp", "3211", "multisine")


def _window(t: np.ndarray, duration: float) -> np.ndarray:
    return (t >= 0.0) & (t < duration)


def log_chirp(
    t: np.ndarray | float, amplitude: float, duration: float, w0: float = SWEEP_RANGE[0], w1: float = SWEEP_RANGE[1]
) -> np.ndarray:
    """Logarithmic frequency sweep ``A sin(phi(t))``, instantaneous frequency ``w0 (w1/w0)^(t/T)``.

    Parameters
    ----------
    t : array_like
        Time from the start of the sweep, s; the signal is 0 outside ``[0, duration)``.
    amplitude : float
        Peak value, normalised command units.
    duration : float
        Sweep length T, s (> 0).
    w0, w1 : float
        Start and end frequencies, rad/s (0 < w0 < w1).

    Returns
    -------
    ndarray
        The signal at ``t`` (same shape).
    """
    if not (0.0 < w0 < w1 and duration > 0.0):
        raise ConfigError(f"chirp needs 0 < w0 < w1 and duration > 0, got w0={w0}, w1={w1}, duration={duration}")
    t = np.asarray(t, dtype=float)
    k = math.log(w1 / w0)
    phase = w0 * duration / k * np.expm1(k * t / duration)  # integral of the instantaneous frequency
    return np.where(_window(t, duration), amplitude * np.sin(phase), 0.0)


def doublet_3211(t: np.ndarray | float, amplitude: float, unit: float) -> np.ndarray:
    """3-2-1-1 input: +A for 3 units, -A for 2, +A for 1, -A for 1 (7 units long).

    Parameters
    ----------
    t : array_like
        Time from the start, s.
    amplitude : float
        Pulse height, normalised command units.
    unit : float
        Length of the shortest pulse, s (> 0); its spectrum peaks near ``1.6 / unit`` rad/s.
    """
    if unit <= 0.0:
        raise ConfigError(f"3-2-1-1 'unit' must be > 0 s, got {unit}")
    t = np.asarray(t, dtype=float)
    edges = np.array([0.0, 3.0, 5.0, 6.0, 7.0]) * unit
    signs = np.array([1.0, -1.0, 1.0, -1.0, 0.0])
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, 4)
    return np.where(_window(t, 7.0 * unit), amplitude * signs[idx], 0.0)


def multisine(
    t: np.ndarray | float,
    amplitude: float,
    duration: float,
    w0: float = SWEEP_RANGE[0],
    w1: float = SWEEP_RANGE[1],
) -> np.ndarray:
    """Schroeder-phased multisine of the harmonics of ``2 pi / duration`` within ``[w0, w1]``, peak ``amplitude``.

    Equal component amplitudes, Schroeder phases ``-pi k (k - 1) / N`` (low crest factor); the sum is
    scaled by its peak over one period on a 8192-point grid and clipped at the amplitude, so the peak
    never exceeds it.

    Parameters
    ----------
    t : array_like
        Time from the start, s; 0 outside ``[0, duration)``.
    amplitude : float
        Peak value, normalised command units.
    duration : float
        Period and length, s; sets the frequency resolution ``2 pi / duration``.
    w0, w1 : float
        Band, rad/s.
    """
    base = 2.0 * math.pi / duration if duration > 0.0 else 0.0
    harmonics = np.arange(max(1, math.ceil(w0 / base - 1e-9)), math.floor(w1 / base + 1e-9) + 1) if base else []
    if len(harmonics) == 0:
        raise ConfigError(f"multisine: no harmonic of 2 pi / {duration} s in [{w0}, {w1}] rad/s")
    n = len(harmonics)
    phases = -math.pi * np.arange(n) * (np.arange(n) + 1) / n

    def raw(s: np.ndarray) -> np.ndarray:
        return np.sin(np.multiply.outer(s, base * harmonics) + phases).sum(axis=-1)

    peak = np.abs(raw(np.linspace(0.0, duration, 8192, endpoint=False))).max()
    t = np.asarray(t, dtype=float)
    value = np.clip(amplitude * raw(t) / peak, -amplitude, amplitude)
    return np.where(_window(t, duration), value, 0.0)


@dataclass(frozen=True)
class Manoeuvre:
    """One excitation signal on one channel.

    Attributes
    ----------
    channel : str
        Input name (``lon``, ``lat``, ``col``, ``ped``).
    kind : str
        ``chirp``, ``3211`` or ``multisine``.
    start : float
        Start time, s.
    amplitude : float
        Peak, normalised command units (0 < A <= 1).
    duration : float
        Length, s (for ``3211`` the unit is ``duration / 7``).
    band : tuple of float
        ``(w0, w1)``, rad/s, for chirps and multisines.
    """

    channel: str
    kind: str
    start: float
    amplitude: float
    duration: float
    band: tuple[float, float] = SWEEP_RANGE

    def __post_init__(self) -> None:
        if self.channel not in INPUT_NAMES:
            raise ConfigError(f"excitation channel must be one of {list(INPUT_NAMES)}, got {self.channel!r}")
        if self.kind not in KINDS:
            raise ConfigError(f"excitation kind must be one of {list(KINDS)}, got {self.kind!r}")
        if not (0.0 < self.amplitude <= 1.0 and self.duration > 0.0):
            raise ConfigError(
                f"excitation needs 0 < amplitude <= 1 and duration > 0, got {self.amplitude}, {self.duration}"
            )

    @property
    def end(self) -> float:
        """End time, s."""
        return self.start + self.duration

    def value(self, t: np.ndarray) -> np.ndarray:
        """Signal at absolute times ``t`` (s)."""
        s = np.asarray(t, dtype=float) - self.start
        if self.kind == "chirp":
            return log_chirp(s, self.amplitude, self.duration, *self.band)
        if self.kind == "3211":
            return doublet_3211(s, self.amplitude, self.duration / 7.0)
        return multisine(s, self.amplitude, self.duration, *self.band)


@dataclass(frozen=True)
class Plan:
    """Manoeuvres flown one after another, never two channels at once.

    Attributes
    ----------
    manoeuvres : tuple of Manoeuvre
        Sorted by start; windows do not overlap.
    """

    manoeuvres: tuple[Manoeuvre, ...]

    def __post_init__(self) -> None:
        ms = tuple(sorted(self.manoeuvres, key=lambda m: m.start))
        for a, b in itertools.pairwise(ms):
            if b.start < a.end - 1e-12:
                raise ConfigError(f"excitation windows overlap: {a.channel} {a.kind} ends at {a.end} s > {b.start} s")
        object.__setattr__(self, "manoeuvres", ms)

    @property
    def duration(self) -> float:
        """End of the last manoeuvre, s."""
        return max((m.end for m in self.manoeuvres), default=0.0)

    def value(self, t: float) -> np.ndarray:
        """Excitation vector (4,) in input order at time t (s)."""
        out = np.zeros(len(INPUT_NAMES))
        for m in self.manoeuvres:
            if m.start <= t < m.end:
                out[INPUT_NAMES.index(m.channel)] += float(m.value(np.array(t)))
        return out


def default_plan(
    amplitudes: Sequence[float] = (0.08, 0.08, 0.08, 0.08),
    sweep: float = 15.0,
    unit: float = 0.3,
    gap: float = 1.5,
    start: float = 1.0,
    band: tuple[float, float] = SWEEP_RANGE,
) -> Plan:
    """Per channel in turn: a log-chirp of ``sweep`` s, then a 3-2-1-1 of ``unit`` s, separated by ``gap`` s.

    With the defaults it lasts ``1 + 4 (15 + 1.5 + 2.1 + 1.5) = 81.4`` s, so a 90 s flight holds it.

    Parameters
    ----------
    amplitudes : sequence of 4 floats
        Peak per channel (lon, lat, col, ped), normalised command units.
    sweep, unit, gap, start : float
        Chirp length, 3-2-1-1 unit, pause after each manoeuvre, first start; s.
    band : (float, float)
        Sweep range, rad/s.
    """
    ms, t = [], start
    for name, amp in zip(INPUT_NAMES, amplitudes, strict=True):
        ms.append(Manoeuvre(name, "chirp", t, amp, sweep, band))
        t += sweep + gap
        ms.append(Manoeuvre(name, "3211", t, amp, 7.0 * unit))
        t += 7.0 * unit + gap
    return Plan(tuple(ms))
