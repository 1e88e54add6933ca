# SPDX-License-Identifier: GPL-3.0-or-later
"""Measurements on the vertical trace of an oscillating block (the consistency study's analysis).

Every function takes a sampled signal ``y(t)`` = the top centre's height minus its static height
[m] at times ``t`` [s] (both ``(#K,)`` arrays, ``t`` increasing, roughly uniform), as it is after
the block is released from rest above its static equilibrium: ``y(0) > 0``.

A quantity that the signal does not define (an over-damped run has no frequency) is returned as
``Measured(None, reason)``; a defined one as ``Measured(value, None)``.

Definitions used throughout:

- a *crossing* is a change of sign of ``y`` with hysteresis: ``y`` must pass beyond
  ``band = BAND * |y(0)|`` on the other side, so that a wiggle around zero is not a crossing;
- a *lobe* is the part of the signal between two crossings; its *extreme* is its largest ``|y|``;
- the *frequency* is that of the dominant mode (the larger at t = 0) of a fit of one or two damped
  sines ``A exp(-s t) cos(2 pi f t + phi)`` plus a constant, started from the FFT peak: on a body
  that rocks as well as bounces, z(t) holds two modes, and a one-sine fit would pick either;
- the *first overshoot* is the extreme of the first negative lobe (the largest excursion below the
  static height after release, the main peak and not a wiggle);
- the *logarithmic decrement* is ``s / f`` (per full period) of the dominant mode of the fit; as a
  cross-check, also from the regression of ``log |extreme|`` of successive complete lobes on time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# hysteresis band of a crossing, relative to the initial offset |y(0)|
BAND = 0.02
# a damped-sine fit is accepted when it explains at least this fraction of the signal's variance
MIN_FIT_R2 = 0.3
# fewest complete lobes for a decrement from the peaks
MIN_LOBES = 3
# a second mode is kept in the fit when it explains this much more of the variance
TWO_MODE_GAIN = 0.02
# fewest periods of the fitted frequency in the record for it to count as an oscillation
MIN_PERIODS = 2.0


@dataclass(frozen=True)
class Measured:
    """A measured value, or None with the reason why it is undefined."""

    value: float | None
    reason: str | None = None


@dataclass(frozen=True)
class SineFit:
    """The dominant mode ``amplitude exp(-decay_rate t) cos(2 pi frequency t + phase)`` of a fit of one
    or two damped sines plus ``offset`` to a signal; ``other_frequency`` is the second mode's, if any."""

    frequency: float   # [Hz]
    decay_rate: float  # s [1/s]
    amplitude: float   # [m], at t = 0
    phase: float       # [rad], at t = 0
    offset: float      # [m]
    r2: float          # fraction of the variance explained by the whole fit
    other_frequency: float | None = None  # [Hz]

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """The dominant mode plus offset at times ``t`` [s] (the second mode left out)."""
        t = np.asarray(t, dtype=float)
        return self.amplitude * np.exp(-self.decay_rate * t) * np.cos(2 * np.pi * self.frequency * t + self.phase) \
            + self.offset


def _check(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated float arrays; raises ValueError for mismatched, short or non-finite input."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise ValueError(f"t and y must be 1-d arrays of one length, got shapes {t.shape} and {y.shape}")
    if t.size < 8:
        raise ValueError(f"need at least 8 samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise ValueError("the signal is not finite (NaN or inf)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("times must increase")
    return t, y


def lobes(t: np.ndarray, y: np.ndarray, band: float = BAND) -> list[tuple[int, int]]:
    """The lobes of ``y`` as half-open sample ranges ``(start, stop)``, in order.

    A new lobe starts where ``y`` first passes beyond ``band * |y(0)|`` on the side opposite the
    current lobe. The first lobe starts at sample 0; the last one ends at the end of the record
    (it may be incomplete).
    """
    t, y = _check(t, y)
    threshold = band * abs(y[0])
    sign = 1.0 if y[0] >= 0 else -1.0
    starts = [0]
    for k in range(1, y.size):
        if sign * y[k] < -threshold:
            # walk back to the actual sign change, so that the lobe holds its own samples only
            j = k
            while j > starts[-1] + 1 and sign * y[j - 1] < 0:
                j -= 1
            starts.append(j)
            sign = -sign
    stops = starts[1:] + [y.size]
    return list(zip(starts, stops))


def fft_peak_frequency(t: np.ndarray, y: np.ndarray) -> float:
    """Frequency [Hz] of the largest peak of the (zero-padded, mean-removed) spectrum of ``y``."""
    t, y = _check(t, y)
    dt = (t[-1] - t[0]) / (t.size - 1)
    n = 1 << int(math.ceil(math.log2(8 * t.size)))
    spectrum = np.abs(np.fft.rfft(y - y.mean(), n))
    freqs = np.fft.rfftfreq(n, dt)
    spectrum[0] = 0.0
    return float(freqs[int(np.argmax(spectrum))])


def _modes(x: np.ndarray, params: np.ndarray) -> np.ndarray:
    """Sum of damped sines ``a exp(-s x) cos(2 pi f x + phi)``, params = (c, a1, s1, f1, phi1, a2, ...)."""
    result = np.full_like(x, params[0])
    for a, s, f, phi in np.reshape(params[1:], (-1, 4)):
        result += a * np.exp(-s * x) * np.cos(2.0 * np.pi * f * x + phi)
    return result


def _least_squares(x: np.ndarray, y: np.ndarray, starts: list[np.ndarray], nyquist: float,
                   duration: float) -> tuple[np.ndarray | None, float]:
    """Best of the fits of _modes from each start: (params, sum of squared residuals)."""
    from scipy.optimize import curve_fit

    best, best_cost = None, np.inf
    for p0 in starts:
        n_modes = (len(p0) - 1) // 4
        lower = [-np.inf] + [-np.inf, -10.0 / duration, 0.0, -2 * np.pi] * n_modes
        upper = [np.inf] + [np.inf, np.inf, nyquist, 2 * np.pi] * n_modes
        p0 = np.clip(p0, np.array(lower) + 1e-12, np.array(upper) - 1e-12)
        try:
            params, _ = curve_fit(lambda x, *p: _modes(x, np.array(p)), x, y, p0=p0,
                                  bounds=(lower, upper), maxfev=20000)
        except (RuntimeError, ValueError):
            continue
        cost = float(np.sum((_modes(x, params) - y) ** 2))
        if np.isfinite(cost) and cost < best_cost:
            best, best_cost = params, cost
    return best, best_cost


def fit_damped_sine(t: np.ndarray, y: np.ndarray) -> SineFit | None:
    """Least-squares fit of one damped sine plus offset to ``y(t)``, started at the FFT peak; then of
    two, kept if it explains at least TWO_MODE_GAIN more of the variance. The dominant mode is the one
    of larger amplitude at t = 0 (the one the release excites most).

    Returns None when no fit converges or the best one explains less than MIN_FIT_R2 of the variance.
    """
    t, y = _check(t, y)
    x = t - t[0]
    duration = x[-1]
    nyquist = 0.5 * (t.size - 1) / duration
    variance = float(np.sum((y - y.mean()) ** 2))
    if variance == 0.0:
        return None

    # one mode: FFT peak frequency, several decay rates (the badly conditioned parameter)
    f0 = max(fft_peak_frequency(t, y), 1.0 / duration)
    a0 = float(np.max(np.abs(y)))
    one, cost = _least_squares(x, y, [np.array([0.0, a0, s0, f0, 0.0]) for s0 in (0.0, 0.1 * f0, 0.5 * f0, 2 * f0)],
                               nyquist, duration)
    if one is None:
        return None
    params, r2 = one, 1.0 - cost / variance

    # two modes: the second started at the FFT peak of what the first leaves
    residual = y - _modes(x, one)
    f1 = max(fft_peak_frequency(t, residual), 1.0 / duration)
    a1 = float(np.max(np.abs(residual)))
    starts = [np.concatenate([one, [a1, s1, f1, 0.0]]) for s1 in (0.1 * f1, f1)]
    two, cost2 = _least_squares(x, y, starts, nyquist, duration)
    if two is not None and 1.0 - cost2 / variance >= r2 + TWO_MODE_GAIN:
        params, r2 = two, 1.0 - cost2 / variance
    if r2 < MIN_FIT_R2:
        return None

    # the dominant mode, referred to t = 0 rather than the first sample
    modes = np.reshape(params[1:], (-1, 4))
    order = np.argsort(-np.abs(modes[:, 0] * np.exp(modes[:, 1] * t[0])))
    a, s, f, phi = (float(v) for v in modes[order[0]])
    other = float(modes[order[1], 2]) if len(modes) > 1 else None
    return SineFit(frequency=f, decay_rate=s, amplitude=a * math.exp(s * t[0]), phase=phi - 2 * np.pi * f * t[0],
                   offset=float(params[0]), r2=r2, other_frequency=other)


def _over_damped_reason(band: float) -> str:
    return f"over-damped: z - z_static never crosses zero (beyond {band:g} of the initial offset)"


def frequency(t: np.ndarray, y: np.ndarray, band: float = BAND) -> tuple[Measured, SineFit | None]:
    """Frequency [Hz] of the dominant mode of ``y(t)`` from a damped-sine fit, and the fit itself."""
    if len(lobes(t, y, band)) < 2:
        return Measured(None, _over_damped_reason(band)), None
    fit = fit_damped_sine(t, y)
    if fit is None:
        return Measured(None, f"damped-sine fit failed or explains < {MIN_FIT_R2:g} of the variance"), None
    duration = float(np.asarray(t)[-1] - np.asarray(t)[0])
    if fit.frequency * duration < MIN_PERIODS:
        return Measured(None, f"not an oscillation: the fit gives {fit.frequency:.3g} Hz, fewer than "
                              f"{MIN_PERIODS:g} periods in the record"), None
    return Measured(fit.frequency), fit


def first_overshoot(t: np.ndarray, y: np.ndarray, band: float = BAND) -> Measured:
    """First-overshoot amplitude [m]: ``-min y`` over the first negative lobe after release."""
    parts = lobes(t, y, band)
    if len(parts) < 2:
        return Measured(None, _over_damped_reason(band))
    start, stop = parts[1]
    return Measured(float(-np.min(np.asarray(y, dtype=float)[start:stop])))


def log_decrement(fit: SineFit | None, reason: str | None = None) -> Measured:
    """Logarithmic decrement per full period (dimensionless) of the fit's dominant mode: ``s / f``.

    ``reason``: why there is no fit (the frequency's reason), reported when ``fit`` is None.
    """
    if fit is None:
        return Measured(None, reason or "no damped-sine fit")
    return Measured(fit.decay_rate / fit.frequency)


def log_decrement_peaks(t: np.ndarray, y: np.ndarray, frequency: float | None = None,
                        band: float = BAND) -> Measured:
    """Logarithmic decrement per full period from the peaks: the slope ``-s`` of ``log |extreme|`` of
    the complete lobes against the times of the extremes, times the period ``1 / f`` (``frequency``
    [Hz] if given, else from the lobes' spacing). Needs MIN_LOBES complete lobes.

    A cross-check of ``log_decrement``: on a signal of two modes it mixes them.
    """
    t, y = _check(t, y)
    parts = lobes(t, y, band)
    if len(parts) < 2:
        return Measured(None, _over_damped_reason(band))
    parts = parts[:-1]  # the last lobe may be cut by the end of the record
    if len(parts) < MIN_LOBES:
        return Measured(None, f"fewer than {MIN_LOBES} complete half-oscillations beyond {band:g} of the "
                              f"initial offset")
    peaks = [start + int(np.argmax(np.abs(y[start:stop]))) for start, stop in parts]
    slope = np.polyfit(t[peaks], np.log(np.abs(y[peaks])), 1)[0]
    f = frequency if frequency else 0.5 / float(np.mean(np.diff(t[peaks])))
    return Measured(float(-slope / f))


def damping_ratio(decrement: float | None) -> float | None:
    """Damping ratio ``zeta = delta / sqrt(4 pi^2 + delta^2)`` of a mode with log decrement ``delta``."""
    if decrement is None:
        return None
    return float(decrement / math.sqrt(4.0 * math.pi**2 + decrement**2))


def lateral_drift(xy: np.ndarray, xy_rest: np.ndarray) -> float:
    """Largest horizontal distance [m] of a point from its rest position.

    ``xy``: ``(#K, 2)`` or ``(#K, 3)`` positions over time (only x and y are used); ``xy_rest``: its
    rest position (2 or 3 components).
    """
    xy = np.asarray(xy, dtype=float)[:, :2]
    rest = np.asarray(xy_rest, dtype=float)[:2]
    if not np.all(np.isfinite(xy)):
        raise ValueError("the positions are not finite (NaN or inf)")
    return float(np.max(np.hypot(xy[:, 0] - rest[0], xy[:, 1] - rest[1])))


def spread(values: list[float | None]) -> tuple[Measured, int]:
    """Relative spread ``(max - min) / mean`` of the non-null values, and how many there were.

    Undefined (None with a reason) with fewer than two values or a mean of zero.
    """
    used = [float(v) for v in values if v is not None]
    if len(used) < 2:
        return Measured(None, f"defined on {len(used)} mesh(es); a spread needs two"), len(used)
    mean = float(np.mean(used))
    if mean == 0.0:
        return Measured(None, "mean is zero"), len(used)
    return Measured((max(used) - min(used)) / abs(mean)), len(used)
