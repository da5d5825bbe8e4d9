"""The standard tests' phaseless Butterworth (analysis/filters.py) is scipy.signal's filtfilt(*butter(...)),
without importing scipy.signal: the same design and the same filtered signals."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, filtfilt, sosfiltfilt

from evesc.analysis import filters


@pytest.mark.parametrize("order, wn", [(6, 0.012), (6, 0.02), (2, 0.3), (4, 0.5), (1, 0.05)])
def test_the_design_is_scipys(order, wn):
    b, a = filters.butterworth_ba(order, wn)
    b_ref, a_ref = butter(order, wn)
    assert np.allclose(b, b_ref, rtol=1e-10, atol=0) and np.allclose(a, a_ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("order, wn", [(6, 0.012), (6, 0.02), (2, 0.3)])
def test_the_filtered_signal_is_scipys(order, wn):
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 6.0, 0.001)
    # A step, a sine with dwell-like pulse, noise and an offset: what a yaw-rate trace holds.
    signal = 0.3 + 0.5 * np.sin(2 * np.pi * 0.7 * t) * (t > 1) + 0.02 * rng.normal(size=t.size) + (t > 3.2)
    ours = filters.filtfilt(signal, order, wn)
    # scipy's numerically sound form, with filtfilt's default padding: the same to rounding.
    sections = sosfiltfilt(butter(order, wn, output="sos"), signal, padlen=3 * (order + 1))
    assert np.max(np.abs(ours - sections)) < 1e-11 * np.max(np.abs(sections))
    # The polynomial form (scipy's filtfilt(*butter(...))) within its own ill-conditioning.
    assert np.max(np.abs(ours - filtfilt(*butter(order, wn), signal))) < 1e-5 * np.max(np.abs(sections))


def test_a_constant_passes_unchanged_and_the_dc_gain_is_one():
    x = np.full(3000, 2.5)
    assert np.allclose(filters.filtfilt(x, 6, 0.012), 2.5, rtol=1e-12)


def test_a_tone_far_above_the_cutoff_is_removed():
    t = np.arange(0.0, 10.0, 0.001)
    y = filters.filtfilt(np.sin(2 * np.pi * 60.0 * t), 6, 0.012)   # 60 Hz through the 6 Hz filter, twice
    # |H|^2 = 1 / (1 + 10^12) there; away from the ends, whose transients die out as exp(-9.8 t/s).
    assert np.max(np.abs(y[3000:-3000])) < 1e-9


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="cutoff"):
        filters.butterworth_zpk(6, 1.2)
    with pytest.raises(ValueError, match="more than 21 samples"):
        filters.filtfilt(np.ones(10), 6, 0.1)
