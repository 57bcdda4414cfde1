"""Signal processing: zero-phase filters, spectra, dominant frequencies.

Pure functions on arrays. The sampling rate is always passed explicitly, keyword-only, and a
cut-off at or above Nyquist is an error, never silently changed.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sp_fft
from scipy import signal as sp_signal

from fieldtest.errors import SignalError


def _check_cutoff(cutoff_hz: float, sfreq_hz: float, name: str = "cutoff_hz") -> None:
    nyquist = sfreq_hz / 2.0
    if not (cutoff_hz > 0):
        raise SignalError(f"{name} ({cutoff_hz:g}) must be positive")
    if cutoff_hz >= nyquist:
        raise SignalError(f"{name} ({cutoff_hz:g}) must be less than the Nyquist frequency {nyquist:g}")


def butter_lowpass_sos(*, sfreq_hz: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Second-order sections of a Butterworth low-pass.

    Raises
    ------
    SignalError
        When ``cutoff_hz`` is not positive or not below Nyquist, or ``order`` < 1.
    """
    _check_cutoff(cutoff_hz, sfreq_hz)
    if order < 1:
        raise SignalError(f"order ({order}) must be at least 1")
    return sp_signal.butter(order, cutoff_hz, btype="low", fs=sfreq_hz, output="sos")


def lowpass(x: np.ndarray, *, sfreq_hz: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass (``sosfiltfilt``): the magnitude response is squared.

    Parameters
    ----------
    x
        Samples, uniformly spaced, without NaN. Filtered along the last axis.
    sfreq_hz
        Sampling rate.
    cutoff_hz
        -3 dB frequency of the single pass; after the forward-backward pass the gain there is -6 dB.
    order
        Butterworth order of the single pass.

    Returns
    -------
    numpy.ndarray
        A new array; ``x`` is not changed.

    Raises
    ------
    SignalError
        Cut-off out of range, or too few samples for the filter's padding.
    """
    sos = butter_lowpass_sos(sfreq_hz=sfreq_hz, cutoff_hz=cutoff_hz, order=order)
    x = np.asarray(x, dtype=float)
    padlen = 3 * (2 * len(sos) + 1)
    if x.shape[-1] <= padlen:
        raise SignalError(f"the signal has {x.shape[-1]} samples; a low-pass of order {order} needs more than {padlen}")
    return sp_signal.sosfiltfilt(sos, x, axis=-1)


def detrend(x: np.ndarray) -> np.ndarray:
    """Remove the mean and linear trend along the last axis (a new array).

    The least-squares line has a closed form on equally spaced samples: with ``t`` centred,
    the mean and the slope ``Σ t·x / Σ t²`` are uncorrelated. This is scipy's
    ``detrend(type="linear")`` to rounding, at half its cost (scipy solves a least-squares
    problem); Welch segments are detrended with it too.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    t = np.arange(n) - (n - 1) / 2.0
    tt = float(t @ t)
    # NumPy's own sum, not BLAS: a threaded BLAS sums in an order that depends on its threads,
    # and a run must give the same numbers in a pool worker as in the main process
    slope = (x * t).sum(axis=-1) / tt if tt > 0 else np.zeros(x.shape[:-1])
    return x - x.mean(axis=-1, keepdims=True) - np.asarray(slope)[..., None] * t


@dataclass(frozen=True)
class Spectrum:
    """A single-sided spectrum: ``amplitude`` per frequency bin (unit of the signal, or unit²/Hz for a PSD)."""

    freq_hz: np.ndarray
    amplitude: np.ndarray

    @property
    def resolution_hz(self) -> float:
        return float(self.freq_hz[1] - self.freq_hz[0])


@functools.lru_cache(maxsize=4)
def _window(name: str, n: int) -> np.ndarray:
    """A symmetric window, read-only: every signal of a run has the same length, so it is computed once."""
    w = sp_signal.get_window(name, n, fftbins=False)
    w.flags.writeable = False
    return w


def amplitude_spectrum(x: np.ndarray, *, sfreq_hz: float, window: str = "hann") -> Spectrum:
    """Single-sided FFT amplitude spectrum after removing mean and linear trend.

    The window's coherent gain is divided out, so a sine of amplitude A peaks at about A.
    The FFT length is ``scipy.fft.next_fast_len`` of the record, so the resolution is
    ``sfreq_hz / nfft``. ``x`` must be uniformly sampled and finite.
    """
    x = detrend(x)
    n = x.size
    if n < 8:
        raise SignalError(f"the signal has {n} samples; a spectrum needs at least 8")
    w = _window(window, n) if window else np.ones(n)
    gain = w.sum()
    nfft = sp_fft.next_fast_len(n, real=True)
    spec = np.abs(sp_fft.rfft(x * w, n=nfft)) * 2.0 / gain
    spec[0] /= 2.0
    return Spectrum(sp_fft.rfftfreq(nfft, d=1.0 / sfreq_hz), spec)


def segment_psds(x: np.ndarray, *, sfreq_hz: float, segment_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies and the PSD of each Hann segment (50 % overlap, linear trend removed), K × F."""
    x = np.asarray(x, dtype=float)
    nperseg = int(min(x.size, max(16, round(segment_s * sfreq_hz))))
    nfft = sp_fft.next_fast_len(nperseg, real=True)
    f, _, psds = sp_signal.spectrogram(x, fs=sfreq_hz, window="hann", nperseg=nperseg, noverlap=nperseg // 2,
                                       nfft=nfft, detrend=detrend, scaling="density", mode="psd")
    return f, psds.T


def welch_psd(x: np.ndarray, *, sfreq_hz: float, segment_s: float = 60.0) -> Spectrum:
    """Welch power spectral density (unit²/Hz) for long records, Hann segments with 50 % overlap.

    Each segment loses its own mean and linear trend, which also removes the record's. This
    is ``scipy.signal.welch`` with ``detrend="linear"`` (to rounding), as the mean of
    :func:`segment_psds`: scipy's ``welch`` calls a detrend function once per segment, its
    ``spectrogram`` once for all of them (on an hour's record 0.085 s against 0.114 s).
    """
    f, psds = segment_psds(x, sfreq_hz=sfreq_hz, segment_s=segment_s)
    return Spectrum(f, psds.mean(axis=0))


@dataclass(frozen=True)
class Peak:
    freq_hz: float
    amplitude: float


@dataclass(frozen=True)
class DominantFrequency:
    """The strongest spectral peak in a band, refined between bins, and the next ones."""

    dominant_hz: float
    amplitude: float
    resolution_hz: float
    band_hz: tuple[float, float]
    next_peaks: list[Peak] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "dominant_hz": self.dominant_hz,
            "amplitude": self.amplitude,
            "resolution_hz": self.resolution_hz,
            "band_hz": list(self.band_hz),
            "next_peaks": [{"freq_hz": p.freq_hz, "amplitude": p.amplitude} for p in self.next_peaks],
        }


def _refine(spec: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets in bins and amplitudes of the peaks at bins ``k``, by a parabola through the log-amplitudes.

    A peak at either end of the spectrum, or where the parabola does not open downwards,
    keeps its bin and amplitude.
    """
    k = np.asarray(k, dtype=int)
    delta, amp = np.zeros(k.size), spec[k].astype(float)
    inner = (k > 0) & (k < spec.size - 1)
    ki = k[inner]
    a, b, c = (np.log(np.maximum(spec[ki + d], np.finfo(float).tiny)) for d in (-1, 0, 1))
    denom = a - 2 * b + c
    ok = denom < 0
    d = np.where(ok, 0.5 * (a - c) / np.where(ok, denom, -1.0), 0.0)
    delta[inner] = d
    amp[inner] = np.where(ok, np.exp(b - 0.25 * (a - c) * d), spec[ki])
    return delta, amp


def dominant_frequency(spectrum: Spectrum, *, band_hz: tuple[float, float] = (0.2, 5.0),
                       n_next: int = 3) -> DominantFrequency | None:
    """The largest local maximum of ``spectrum`` inside ``band_hz``, refined by interpolation.

    Returns ``None`` when the band holds no local maximum (for example a flat-lined channel).

    Raises
    ------
    SignalError
        When the band is empty or reversed.
    """
    lo, hi = band_hz
    if not (0 <= lo < hi):
        raise SignalError(f"band_hz ({lo:g}, {hi:g}) must satisfy 0 <= low < high")
    f, a = spectrum.freq_hz, spectrum.amplitude
    # local maxima inside the band; the bins either side of it only decide whether its edge bins are maxima
    first, last = np.searchsorted(f, lo, side="left"), np.searchsorted(f, hi, side="right")
    start = max(first - 1, 0)
    peaks, _ = sp_signal.find_peaks(a[start : last + 1])
    peaks = peaks + start
    peaks = peaks[(f[peaks] >= lo) & (f[peaks] <= hi)]
    if peaks.size == 0 or not np.any(a[peaks] > 0):
        return None
    df = spectrum.resolution_hz
    delta, amp = _refine(a, peaks)
    order = np.argsort(-amp, kind="stable")[: n_next + 1]
    refined = [Peak(float(f[k] + dk * df), float(ak)) for k, dk, ak in zip(peaks[order], delta[order], amp[order],
                                                                          strict=True)]
    best = refined[0]
    return DominantFrequency(best.freq_hz, best.amplitude, df, (float(lo), float(hi)), refined[1:])


def lowpass_valid(x: np.ndarray, valid: np.ndarray, *, sfreq_hz: float, cutoff_hz: float, order: int = 4,
                  edge_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`lowpass` on each run of valid samples separately, so no gap is filtered across.

    Runs too short for the filter, and ``edge_s`` at both ends of every run (where the
    filter's start-up transient sits), become invalid.

    Returns
    -------
    filtered, valid
        Invalid samples are NaN.
    """
    from fieldtest.core.clean import segments

    filt = _zero_phase(sfreq_hz, cutoff_hz, order)
    padlen = 3 * (2 * len(filt.sos) + 1)
    edge = int(round(edge_s * sfreq_hz))
    x = np.asarray(x, dtype=float)
    out = np.full(x.shape, np.nan)
    keep = np.zeros(x.shape, dtype=bool)
    for a, b in segments(valid):
        if b - a <= max(padlen, 2 * edge):
            continue
        out[a:b] = filt(x[a:b])
        keep[a + edge : b - edge] = True
    out[~keep] = np.nan
    return out, keep


@dataclass(frozen=True)
class _ZeroPhase:
    """``scipy.signal.sosfiltfilt(sos, x)`` of 1-D arrays, with what depends on the filter alone computed once.

    A run low-passes each valid stretch of each column on its own: hundreds of calls, in
    which ``sosfiltfilt`` computed the same initial state (``sosfilt_zi``) every time, a third
    of its cost on the one-hour run. The steps are scipy's own, in its order: the odd extension
    by ``pad`` samples at each end, ``sosfilt`` forward from the steady state at the first
    sample, backward from the last, then the extension cut off. So the numbers are scipy's to
    the bit (``tests/test_dsp.py`` compares them).
    """

    sos: np.ndarray
    zi: np.ndarray
    pad: int

    def __call__(self, x: np.ndarray) -> np.ndarray:
        n = self.pad
        if x.size <= n:
            raise SignalError(f"the signal has {x.size} samples; this low-pass needs more than {n}")
        ext = np.concatenate((2 * x[:1] - x[n:0:-1], x, 2 * x[-1:] - x[-2:-(n + 2):-1]))
        y, _ = sp_signal.sosfilt(self.sos, ext, zi=self.zi * ext[:1])
        y, _ = sp_signal.sosfilt(self.sos, y[::-1], zi=self.zi * y[-1:])
        return y[::-1][n:-n]


@functools.lru_cache(maxsize=16)
def _zero_phase(sfreq_hz: float, cutoff_hz: float, order: int) -> _ZeroPhase:
    sos = butter_lowpass_sos(sfreq_hz=sfreq_hz, cutoff_hz=cutoff_hz, order=order)
    zi = sp_signal.sosfilt_zi(sos)
    # sosfiltfilt's default padding: three times the taps, less a section's zero coefficients
    taps = 2 * len(sos) + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    zi.flags.writeable = False  # (sosfilt takes sos only as a writable buffer, though it never writes into it)
    return _ZeroPhase(sos, zi, 3 * taps)
