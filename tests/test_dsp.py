"""Signal processing against known answers: sines, attenuation in dB, zero phase, gaps, spikes."""

from __future__ import annotations

import numpy as np
import pytest

from fieldtest.core.clean import bridge, hampel, resample, segments, uniform_grid
from fieldtest.core.dsp import amplitude_spectrum, dominant_frequency, lowpass, lowpass_valid, welch_psd
from fieldtest.errors import SignalError

RATES = [260.0, 173.3]  # the nominal rate, and an awkward one


def _sine(f_hz, fs, duration_s=120.0, amp=1.0, phase=0.3):
    t = np.arange(int(duration_s * fs)) / fs
    return t, amp * np.sin(2 * np.pi * f_hz * t + phase)


@pytest.mark.parametrize("fs", RATES)
@pytest.mark.parametrize("f", [0.59, 0.84])
def test_dominant_frequency_lands_within_one_bin(fs, f):
    rng = np.random.default_rng(1)
    t, x = _sine(f, fs, amp=1.5)
    x = x + 0.2 * rng.standard_normal(t.size) + 0.01 * t + 3.0  # noise, a trend and an offset
    spec = amplitude_spectrum(x, sfreq_hz=fs)
    dom = dominant_frequency(spec)
    assert abs(dom.dominant_hz - f) < spec.resolution_hz
    assert dom.resolution_hz == pytest.approx(spec.resolution_hz)
    assert dom.amplitude == pytest.approx(1.5, rel=0.05)  # the Hann window's gain is divided out


def test_next_peaks_are_reported():
    fs = 260.0
    t, a = _sine(0.84, fs, amp=1.0)
    _, b = _sine(2.3, fs, amp=0.4)
    dom = dominant_frequency(amplitude_spectrum(a + b, sfreq_hz=fs), n_next=2)
    assert dom.dominant_hz == pytest.approx(0.84, abs=0.01)
    assert dom.next_peaks[0].freq_hz == pytest.approx(2.3, abs=0.01)


def test_no_peak_in_band_is_none():
    assert dominant_frequency(amplitude_spectrum(np.zeros(1000), sfreq_hz=260.0)) is None
    with pytest.raises(SignalError, match=r"band_hz \(5, 1\) must satisfy"):
        dominant_frequency(amplitude_spectrum(np.ones(100), sfreq_hz=260.0), band_hz=(5, 1))


def _gain_db(f_hz, fs, cutoff):
    t, x = _sine(f_hz, fs, duration_s=60.0)
    y = lowpass(x, sfreq_hz=fs, cutoff_hz=cutoff)
    mid = slice(t.size // 4, 3 * t.size // 4)  # away from the ends
    return 20 * np.log10(np.sqrt(np.mean(y[mid] ** 2)) / np.sqrt(np.mean(x[mid] ** 2)))


@pytest.mark.parametrize("fs", RATES)
def test_filter_attenuation_in_db(fs):
    assert _gain_db(0.3, fs, 2.0) > -0.01  # pass band: flat
    assert _gain_db(2.0, fs, 2.0) == pytest.approx(-6.02, abs=0.1)  # cut-off of a forward-backward pass
    assert _gain_db(8.0, fs, 2.0) < -90  # four times the cut-off: 2 × 4th order
    assert _gain_db(26.0, fs, 2.0) < -120  # wheel-rotation ripple at 250 km/h


def test_zero_phase():
    fs = 260.0
    t, x = _sine(0.84, fs, duration_s=60.0)
    y = lowpass(x, sfreq_hz=fs, cutoff_hz=2.0)
    mid = slice(t.size // 4, 3 * t.size // 4)
    # a causal 4th-order Butterworth would delay 0.84 Hz by ~0.1 s; filtfilt not at all
    lags = np.arange(-20, 21)
    c = [np.dot(x[mid], np.roll(y, k)[mid]) for k in lags]
    assert lags[int(np.argmax(c))] == 0
    np.testing.assert_allclose(y[mid], x[mid], atol=2e-3)


def test_cutoff_at_or_above_nyquist_is_an_error():
    with pytest.raises(SignalError, match=r"cutoff_hz \(130\) must be less than the Nyquist frequency 130"):
        lowpass(np.zeros(1000), sfreq_hz=260.0, cutoff_hz=130.0)
    with pytest.raises(SignalError, match=r"cutoff_hz \(-1\) must be positive"):
        lowpass(np.zeros(1000), sfreq_hz=260.0, cutoff_hz=-1.0)


def test_lowpass_does_not_modify_its_input():
    x = np.random.default_rng(0).standard_normal(2000)
    before = x.copy()
    lowpass(x, sfreq_hz=260.0, cutoff_hz=2.0)
    np.testing.assert_array_equal(x, before)


def test_lowpass_valid_never_filters_across_a_gap():
    fs = 260.0
    x = np.zeros(4000)
    x[2000:2100] = 1e6  # what sits in a gap must not leak into its neighbours
    valid = np.ones(4000, dtype=bool)
    valid[2000:2100] = False
    y, ok = lowpass_valid(x, valid, sfreq_hz=fs, cutoff_hz=2.0, edge_s=0.5)
    assert np.all(np.isnan(y[~ok]))
    assert np.nanmax(np.abs(y)) < 1e-9
    assert not ok[2000 - 130 : 2100 + 130].any()  # 0.5 s trimmed each side of the gap
    assert segments(ok) == [(130, 2000 - 130), (2100 + 130, 4000 - 130)]


@pytest.mark.parametrize("order", [1, 2, 3, 4, 7])
def test_each_valid_stretch_is_low_passed_to_the_bit_as_scipys_sosfiltfilt(order):
    """lowpass_valid keeps the filter's initial state between stretches: the numbers stay scipy's."""
    from scipy import signal as sp_signal

    from fieldtest.core.dsp import butter_lowpass_sos

    fs, cutoff = 260.0, 2.0
    sos = butter_lowpass_sos(sfreq_hz=fs, cutoff_hz=cutoff, order=order)
    rng = np.random.default_rng(order)
    x = np.cumsum(rng.standard_normal(20_000)) + 50.0
    valid = np.ones(x.size, dtype=bool)
    # stretches of every length around the shortest one filtered (the padding plus one), and long ones
    cuts = np.cumsum([3 * (2 * len(sos) + 1) + k for k in (0, 1, 2, 5, 40, 700, 3000)])
    valid[cuts] = False
    y, ok = lowpass_valid(x, valid, sfreq_hz=fs, cutoff_hz=cutoff, order=order)
    stretches = [(a, b) for a, b in segments(valid) if b - a > 3 * (2 * len(sos) + 1)]
    assert len(stretches) >= 6 and segments(ok) == stretches
    for a, b in stretches:
        want = sp_signal.sosfiltfilt(sos, x[a:b])
        assert y[a:b].tobytes() == want.tobytes(), (order, a, b)


def test_hampel_finds_isolated_spikes():
    rng = np.random.default_rng(3)
    fs = 260.0
    t = np.arange(5000) / fs
    x = 2.0 * np.sin(2 * np.pi * 0.6 * t) + 0.02 * rng.standard_normal(t.size)
    spiky = x.copy()
    where = [400, 1234, 3333]
    spiky[where] += [3.0, -4.0, 2.5]
    cleaned, spikes = hampel(spiky, half_window=5, n_sigma=6.0, min_deviation=0.5)
    assert np.flatnonzero(spikes).tolist() == where
    assert np.max(np.abs(cleaned - x)) < 0.1


def test_resample_marks_gaps_and_bridges_short_ones():
    fs = 260.0
    t = np.arange(2600) / fs * 1.0001  # slightly fast clock
    x = np.sin(t)
    keep = np.ones(t.size, dtype=bool)
    keep[1000:1002] = False  # 2 missing samples: bridged
    keep[2000:2050] = False  # 50 missing samples: a real gap
    grid = uniform_grid(t[0], t[-1], sfreq_hz=fs)
    out, valid = resample(t[keep], {"x": x[keep]}, grid, max_gap_s=3.5 / fs)
    gap = (grid > t[1999]) & (grid < t[2050])
    assert not valid[gap].any() and np.all(np.isnan(out["x"][gap]))
    assert valid[~gap].all()
    np.testing.assert_allclose(out["x"][valid], np.sin(grid[valid]), atol=1e-5)



def test_resample_is_exact_on_samples_and_linear_between():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    x = np.array([1.0, 3.0, np.nan, 7.0, np.inf])
    y = np.array([0.0, 2.0, 4.0, 6.0, 8.0])
    grid = np.array([0.0, 0.25, 1.0, 1.5, 3.0, 3.5, 4.0])
    out, valid = resample(t, {"x": x, "y": y}, grid, max_gap_s=1.0)
    # a grid point on a sample needs only that sample; between two, both must be finite
    assert valid.tolist() == [True, True, True, False, True, False, False]
    np.testing.assert_array_equal(out["x"][valid], [1.0, 1.5, 3.0, 7.0])
    np.testing.assert_array_equal(out["y"][valid], [0.0, 0.5, 2.0, 6.0])
    assert np.isnan(out["y"][~valid]).all()  # invalid in one column: invalid in all

def test_welch_psd_integrates_to_the_variance():
    fs = 260.0
    x = np.random.default_rng(5).standard_normal(int(600 * fs))
    psd = welch_psd(x, sfreq_hz=fs)
    assert np.trapezoid(psd.amplitude, psd.freq_hz) == pytest.approx(1.0, rel=0.05)


@pytest.mark.parametrize("seconds", [600.0, 75.3, 0.4])
def test_welch_psd_is_scipys_welch_with_a_linear_detrend(seconds):
    from scipy import fft, signal

    fs = 260.0
    rng = np.random.default_rng(11)
    n = int(seconds * fs)
    x = np.cumsum(rng.standard_normal(n)) * 0.01 + rng.standard_normal(n) + 0.002 * np.arange(n)  # drift and trend
    psd = welch_psd(x, sfreq_hz=fs, segment_s=60.0)
    nperseg = min(n, int(60.0 * fs))
    f, want = signal.welch(x, fs=fs, nperseg=nperseg, nfft=fft.next_fast_len(nperseg, real=True), detrend="linear")
    np.testing.assert_array_equal(psd.freq_hz, f)
    np.testing.assert_allclose(psd.amplitude, want, rtol=1e-11, atol=0)


def _resonance(f0: float, zeta: float, rng, *, fs: float = 260.0, duration_s: float = 180.0, red: float = 0.0):
    """A mode of natural frequency f0 and damping ζ driven by white noise; optionally low-frequency wind on top."""
    from scipy import signal

    n = int(duration_s * fs)
    w0 = 2 * np.pi * f0
    b, a = signal.bilinear([w0**2], [1, 2 * zeta * w0, w0**2], fs)
    x = signal.lfilter(b, a, rng.standard_normal(n + 20_000))[20_000:]
    if red:
        bl, al = signal.butter(1, 0.15, fs=fs)
        x = x / x.std() + red * 30 * signal.lfilter(bl, al, rng.standard_normal(n + 20_000))[20_000:]
    return x


@pytest.mark.parametrize(("zeta", "red"), [(0.1, 0.0), (0.1, 1.0)])
def test_spectral_peak_finds_a_mode_and_its_uncertainty_covers(zeta, red):
    """180 s records of a 0.48 Hz mode: within 0.03 Hz in most runs, and the stated uncertainty covers the error."""
    from fieldtest.core.spectral_peak import spectral_peak

    rng = np.random.default_rng(11)
    f_peak = 0.48 * np.sqrt(1 - 2 * zeta**2)  # where a driven mode's displacement spectrum peaks
    errors, covered = [], 0
    for _ in range(40):
        peak = spectral_peak(_resonance(0.48, zeta, rng, red=red), sfreq_hz=260.0)
        errors.append(abs(peak.freq_hz - f_peak))
        covered += errors[-1] <= peak.uncertainty_hz
        assert not peak.at_band_edge
    assert np.mean(np.array(errors) <= 0.03) >= 0.925
    assert covered / 40 >= 0.9


def test_spectral_peak_is_not_pulled_down_by_wind():
    """Wind content rising toward 0 Hz pulls the highest bin below the mode; the fitted resonance is not pulled.

    On these 40 records the highest bin, refined by a parabola, is 0.008 Hz low on average.
    """
    from fieldtest.core.spectral_peak import spectral_peak

    rng = np.random.default_rng(5)
    f_peak = 0.48 * np.sqrt(1 - 2 * 0.1**2)
    errors = [spectral_peak(_resonance(0.48, 0.1, rng, red=1.0), sfreq_hz=260.0).freq_hz - f_peak for _ in range(40)]
    assert abs(np.mean(errors)) <= 0.004


@pytest.mark.parametrize("zeta", [0.05, 0.1, 0.2])
def test_spectral_peak_reports_the_modes_damping(zeta):
    from fieldtest.core.spectral_peak import spectral_peak

    rng = np.random.default_rng(7)
    damping = [spectral_peak(_resonance(0.48, zeta, rng), sfreq_hz=260.0).damping_ratio for _ in range(20)]
    assert None not in damping
    assert np.median(damping) == pytest.approx(zeta, abs=0.02)


def test_spectral_peak_flags_a_spectrum_rising_to_the_band_edge():
    from scipy import signal

    from fieldtest.core.spectral_peak import spectral_peak

    rng = np.random.default_rng(2)
    b, a = signal.butter(1, 0.05, fs=260.0)
    wind = signal.lfilter(b, a, rng.standard_normal(260 * 180))  # red noise: power rises toward 0 Hz
    small_mode = 0.02 * _resonance(1.3, 0.1, rng) / _resonance(1.3, 0.1, rng).std()
    peak = spectral_peak(wind * 50 + small_mode, sfreq_hz=260.0)
    assert peak is None or peak.at_band_edge or not peak.clear


def test_spectral_peak_of_a_sine_lands_within_half_a_bin():
    from fieldtest.core.spectral_peak import spectral_peak

    t = np.arange(int(120 * 260)) / 260
    x = np.sin(2 * np.pi * 0.737 * t) + 0.1 * np.random.default_rng(0).standard_normal(t.size)
    peak = spectral_peak(x, sfreq_hz=260.0)
    assert abs(peak.freq_hz - 0.737) <= peak.resolution_hz / 2 <= peak.uncertainty_hz
    assert peak.clear and peak.half_power_width_hz < 3 * peak.resolution_hz


@pytest.mark.parametrize("shape", [(1,), (2,), (9,), (4, 300), (2, 3, 17)])
def test_detrend_is_scipys_linear_detrend(shape):
    from scipy import signal

    from fieldtest.core.dsp import detrend

    x = np.random.default_rng(3).standard_normal(shape) * 100 + np.linspace(0, 50, shape[-1]) + 7
    np.testing.assert_allclose(detrend(x), signal.detrend(x, type="linear"), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", range(6))
def test_bridge_is_the_line_through_every_valid_sample_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(5000).cumsum()
    valid = rng.random(5000) > 0.02 * (seed + 1)  # scattered invalid samples
    valid[rng.integers(0, 4000):][:300] = False  # a long gap
    valid[: seed * 10] = False  # invalid at the start (held at the first valid value) ...
    valid[valid.size - seed * 7:] = False  # ... and at the end
    x[~valid] = np.where(rng.random(int((~valid).sum())) < 0.5, np.nan, 1e6)  # a gap's own values are never used
    before = x.copy()
    idx = np.arange(x.size)
    expected = np.interp(idx, idx[valid], x[valid])  # the definition: a line across each gap
    got = bridge(x, valid)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(x, before)  # a new array; the input is left alone
