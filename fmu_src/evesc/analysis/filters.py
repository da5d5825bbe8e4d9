"""The phaseless Butterworth low-pass the standard tests prescribe (FMVSS 126 S7.9: 6 Hz on the yaw rate and
the lateral acceleration), on numpy alone.

The same filter as scipy.signal's ``filtfilt(*butter(order, wn))``: the digital Butterworth of scipy's
``butter`` (analog prototype poles, pre-warped bilinear transform), run forwards and backwards with
scipy's default edge handling (odd extension of 3 (order + 1) samples, the initial state of
``lfilter_zi`` scaled by the first sample). It exists because ``import scipy.signal`` pulls scipy.stats
in and takes longer than a whole `evesc run` of the sine with dwell may take; every
`evesc run` judges its run with it.

How: each pass starts in the steady state of its first sample, so it is that sample times the DC gain plus
the convolution of the rest with the impulse response, done in the frequency domain from the poles and
zeros on an FFT grid long enough for the impulse response to decay below 1e-18. Poles and zeros, not the
polynomial coefficients: the 6th-order polynomial form is ill-conditioned at low cutoffs, so that scipy's
filtfilt(*butter(6, 0.012), x) is off by about 1e-6 of the signal (a constant does not come through as
itself); this agrees with scipy's second-order-section sosfiltfilt, which is not (tests/test_filters.py).
"""

from __future__ import annotations

import functools
import math

import numpy as np


def butterworth_zpk(order: int, wn: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Zeros, poles and gain of the digital low-pass Butterworth of `order` with cutoff wn (a fraction of
    the Nyquist frequency, 0 < wn < 1), as scipy's ``butter(order, wn, output="zpk")``."""
    if not 0.0 < wn < 1.0:
        raise ValueError(f"cutoff {wn!r} must lie between 0 and 1 (a fraction of the Nyquist frequency)")
    m = np.arange(-order + 1, order, 2)
    analog_poles = -np.exp(1j * math.pi * m / (2 * order))       # the prototype's, at 1 rad/s
    warped = 4.0 * math.tan(math.pi * wn / 2.0)                    # pre-warped cutoff, fs = 2
    poles_s = warped * analog_poles
    fs2 = 4.0                                                      # 2 fs for the bilinear transform
    poles = (fs2 + poles_s) / (fs2 - poles_s)
    zeros = -np.ones(order)                                        # the s-plane zeros at infinity go to z = -1
    gain = float(np.real(warped ** order / np.prod(fs2 - poles_s)))
    return zeros, poles, gain


def butterworth_ba(order: int, wn: float) -> tuple[np.ndarray, np.ndarray]:
    """The same filter as polynomial coefficients (b, a), as scipy's ``butter(order, wn)``."""
    zeros, poles, gain = butterworth_zpk(order, wn)
    return np.real(gain * np.poly(zeros)), np.real(np.poly(poles))


@functools.lru_cache(maxsize=16)
def _design(order: int, wn: float, length: int) -> tuple[np.ndarray, float, int]:
    """For signals of `length` samples: the filter's frequency response on an FFT grid long enough for the
    signal and the impulse response to die out (the slowest pole's decay to 1e-18), its DC gain, the size."""
    zeros, poles, gain = butterworth_zpk(order, wn)
    decay = math.log(1e-18) / math.log(float(np.max(np.abs(poles))))
    size = 1 << int(math.ceil(math.log2(length + decay + 1)))
    z = np.exp(-2j * math.pi * np.arange(size // 2 + 1) / size)   # z^-1 on the grid
    numerator = np.prod([1.0 - q * z for q in zeros], axis=0)
    denominator = np.prod([1.0 - p * z for p in poles], axis=0)
    dc_gain = float(np.real(gain * np.prod(1.0 - zeros) / np.prod(1.0 - poles)))
    return gain * numerator / denominator, dc_gain, size


def _from_steady_state(x: np.ndarray, order: int, wn: float) -> np.ndarray:
    """The filter run forwards over x, at rest in the steady state of the constant x[0] before it (what
    scipy's lfilter does from the initial state lfilter_zi * x[0]): x[0] times the DC gain, plus the
    response to x - x[0] from rest."""
    response, dc_gain, size = _design(order, wn, len(x))
    return x[0] * dc_gain + np.fft.irfft(np.fft.rfft(x - x[0], size) * response, size)[:len(x)]


def filtfilt(x: np.ndarray, order: int, wn: float) -> np.ndarray:
    """The Butterworth low-pass of `order` and cutoff wn run forwards and backwards (twice the poles, no phase
    lag), with scipy's default padding: the same as ``scipy.signal.filtfilt(*butter(order, wn), x)``."""
    x = np.asarray(x, dtype=float)
    pad = 3 * (order + 1)   # scipy's default: 3 max(len(a), len(b))
    if len(x) <= pad:
        raise ValueError(f"the signal needs more than {pad} samples, it has {len(x)}")
    extended = np.concatenate((2 * x[0] - x[pad:0:-1], x, 2 * x[-1] - x[-2:-pad - 2:-1]))
    forward = _from_steady_state(extended, order, wn)
    backward = _from_steady_state(forward[::-1], order, wn)[::-1]
    return backward[pad:len(backward) - pad]
