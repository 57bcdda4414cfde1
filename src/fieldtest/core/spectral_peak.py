"""The dominant frequency of a record, with its uncertainty, from a smoothed spectrum.

A single periodogram's highest bin is a poor estimate of a mode's frequency: each bin of a
random process's periodogram scatters by 100 % whatever the record length, so the highest
bin wanders over the resonance (and onto a band edge where low-frequency wind content
rises), and its "resolution" 1/T overstates the accuracy. Here the spectrum is a Welch
average of Hann segments (50 % overlap), and the peak is found in two steps:

1. the highest interior local maximum in the band;
2. around it, a single-degree-of-freedom resonance on a power-law background is fitted to
   the log spectrum by least squares, and the peak is the resonance's own peak, f₀·√(1−2ζ²).

The second step matters on field data: wind puts a background under the roll mode that
rises toward 0 Hz, and the highest bin of the sum sits below the mode's peak (by 0.008 Hz
on average, and by up to 0.07 Hz, for a 0.48 Hz mode at 10 % damping under wind-coloured
forcing on 180 s records). Where the fit fails, or its frequency or damping lands on the
bounds, or the band's highest value is at its edge, the peak falls back to a parabola
through the log spectrum at the highest bin. Its uncertainty comes from the
delete-a-group jackknife of the whole estimate over the segments (Thomson and Chave 1991;
at most 20 groups of consecutive segments), with a t quantile. The half-power width says
how sharp the resonance is. A peak at the band's edge, or one that rises less than a
factor of two above the band's median, is flagged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import optimize, stats

from fieldtest.core.dsp import segment_psds
from fieldtest.errors import SignalError


@dataclass(frozen=True)
class SpectralPeak:
    """The dominant frequency of a record and how far to trust it."""

    freq_hz: float
    uncertainty_hz: float  # 95 % half-width: jackknife over segments, t quantile, at least half a bin
    half_power_width_hz: float | None  # None when the spectrum does not fall to half power inside the band
    density: float  # PSD at the peak, unit²/Hz
    resolution_hz: float  # the Welch segments' bin width
    n_segments: int
    at_band_edge: bool  # the band's highest value is at its edge: the peak may lie outside the band
    clear: bool  # a local maximum at least twice the band's median, with both half-power points in the band
    next_peaks: list[tuple[float, float]] = field(default_factory=list)  # (Hz, PSD) of the next maxima
    damping_ratio: float | None = None  # ζ of the fitted resonance; None when the parabola was used

    def to_dict(self) -> dict:
        out = asdict(self)
        out["next_peaks"] = [{"freq_hz": f, "density": d} for f, d in self.next_peaks]
        return out


def segment_length_s(duration_s: float, preferred_s: float = 20.0) -> float:
    """The Welch segment for a record: ``preferred_s``, but short enough for seven half-overlapping segments."""
    return min(preferred_s, duration_s / 4)


def _interior_maxima(p: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Indices of local maxima of ``p`` strictly inside [lo, hi]."""
    k = np.arange(max(lo, 1), min(hi, p.size - 2) + 1)
    return k[(p[k] > p[k - 1]) & (p[k] >= p[k + 1])]


def _refine(f: np.ndarray, p: np.ndarray, k: int) -> float:
    a, b, c = np.log(np.maximum(p[k - 1: k + 2], np.finfo(float).tiny))
    denom = a - 2 * b + c
    delta = 0.5 * (a - c) / denom if denom < 0 else 0.0
    return float(f[k] + np.clip(delta, -0.5, 0.5) * (f[1] - f[0]))


_ZETA = (0.005, 0.7)  # the damping ratios a fitted resonance may have
_GROUPS = 20  # at most this many groups of segments in the jackknife


class _Resonance:
    """log PSD ≈ log(A / ((f₀² − f²)² + (2ζf₀f)²) + B·(f/f_k)^−β) on the bins around a peak."""

    def __init__(self, f: np.ndarray, k: int, lo: int, hi: int, width_hz: float | None) -> None:
        df = float(f[1] - f[0])
        reach = max(4, int(np.ceil(3 * (width_hz or 4 * df) / df)))
        self.a, self.b = max(lo, k - reach), min(hi, k + reach)
        self.f, self.fk, self.df = f[self.a: self.b + 1], float(f[k]), df
        self.lower = [-np.inf, float(f[self.a]), _ZETA[0], -np.inf, -2.0]
        self.upper = [np.inf, float(f[self.b]), _ZETA[1], np.inf, 8.0]

    def _log_model(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The model's log PSD on the window's bins, and its Jacobian."""
        log_a, f0, zeta, log_b, beta = theta
        f, g = self.f, 2 * zeta * f0 * self.f
        d = (f0 * f0 - f * f) ** 2 + g * g
        u = log_a - np.log(d)
        v = log_b - beta * np.log(f / self.fk)
        out = np.logaddexp(u, v)
        wu = np.exp(u - out)
        jac = np.column_stack([wu, -wu * (4 * f0 * (f0 * f0 - f * f) + 2 * g * 2 * zeta * f) / d,
                               -wu * 2 * g * 2 * f0 * f / d, 1 - wu, -(1 - wu) * np.log(f / self.fk)])
        return out, jac

    def start(self, p: np.ndarray, width_hz: float | None) -> np.ndarray:
        """A first guess from the bin peak, its half-power width and the window's ends."""
        zeta = float(np.clip((width_hz or 4 * self.df) / (2 * self.fk), 0.02, 0.5))
        pk = float(p[self.a: self.b + 1].max())
        base = max(min(p[self.a], p[self.b]), pk * 1e-6)
        return np.array([np.log(pk) + np.log((2 * zeta * self.fk**2) ** 2), self.fk, zeta, np.log(base / 2), 2.0])

    def fit(self, p: np.ndarray, theta0: np.ndarray) -> tuple[float, float, np.ndarray] | None:
        """The resonance's peak frequency, its damping ratio and parameters; None when the fit is not to be trusted."""
        if self.b - self.a + 1 < 7 or not np.all(p[self.a: self.b + 1] > 0):
            return None
        log_p = np.log(p[self.a: self.b + 1])
        theta0 = np.clip(theta0, np.array(self.lower) + 1e-9, np.array(self.upper) - 1e-9)
        try:
            r = optimize.least_squares(lambda th: self._log_model(th)[0] - log_p, theta0,
                                       jac=lambda th: self._log_model(th)[1],
                                       bounds=(self.lower, self.upper), x_scale="jac", ftol=1e-10, xtol=1e-10)
        except (ValueError, np.linalg.LinAlgError):
            return None
        _, f0, zeta, _, _ = r.x
        span = self.upper[1] - self.lower[1]
        pinned = (min(f0 - self.lower[1], self.upper[1] - f0) < 1e-3 * span
                  or not (_ZETA[0] * 1.01 < zeta < _ZETA[1] * 0.99))
        if not r.success or pinned:
            return None
        return float(f0 * np.sqrt(1 - 2 * zeta * zeta)), float(zeta), r.x


def _half_power(f: np.ndarray, p: np.ndarray, k: int, lo: int, hi: int) -> float | None:
    half = p[k] / 2.0
    left = k
    while left > lo and p[left] > half:
        left -= 1
    right = k
    while right < hi and p[right] > half:
        right += 1
    if p[left] > half or p[right] > half:
        return None  # the spectrum stays above half power up to the band's edge
    f_left = np.interp(half, [p[left], p[left + 1]], [f[left], f[left + 1]])
    f_right = np.interp(half, [p[right], p[right - 1]], [f[right], f[right - 1]])
    return float(f_right - f_left)


def spectral_peak(x: np.ndarray, *, sfreq_hz: float, band_hz: tuple[float, float] = (0.2, 5.0),
                  segment_s: float = 20.0, n_next: int = 3) -> SpectralPeak | None:
    """The dominant frequency of ``x`` in ``band_hz``, from a Welch average, with a jackknife uncertainty.

    Parameters
    ----------
    x
        A uniformly sampled record (gaps bridged), in any unit.
    sfreq_hz
        Its sampling rate.
    band_hz
        The band searched.
    segment_s
        Welch segment length: the bin width is 1/segment_s; shorter segments average more.
    n_next
        Further local maxima reported, highest first.

    Returns
    -------
    None when the band holds no interior local maximum (a flat channel, or a spectrum that
    only falls across the band).

    Raises
    ------
    SignalError
        A reversed band, or a record shorter than two segments.
    """
    lo_hz, hi_hz = band_hz
    if not (0 <= lo_hz < hi_hz):
        raise SignalError(f"band_hz ({lo_hz:g}, {hi_hz:g}) must satisfy 0 <= low < high")
    f, S = segment_psds(x, sfreq_hz=sfreq_hz, segment_s=segment_s)
    if S.shape[0] < 2:
        raise SignalError(f"the record ({np.asarray(x).size / sfreq_hz:.1f} s) holds fewer than two segments of "
                          f"{segment_s:g} s; shorten spectrum.peak_segment_s")
    return peak_of_segments(f, S, band_hz=band_hz, n_next=n_next)


def band_bins(f: np.ndarray, band_hz: tuple[float, float]) -> int:
    """How many of the lowest bins :func:`peak_of_segments` looks at for ``band_hz`` (the band and one more)."""
    return min(f.size, int(np.searchsorted(f, band_hz[1], side="right")) + 1)


def peak_of_segments(f: np.ndarray, S: np.ndarray, *, band_hz: tuple[float, float], n_next: int = 3
                     ) -> SpectralPeak | None:
    """:func:`spectral_peak` from the segments' PSDs ``S`` (K × F) at frequencies ``f``.

    Only the first :func:`band_bins` bins are used, so a long record's segments may be kept
    cut to them.
    """
    lo_hz, hi_hz = band_hz
    f, S = f[: band_bins(f, band_hz)], S[:, : band_bins(f, band_hz)]
    K = S.shape[0]
    p = S.mean(axis=0)
    lo, hi = int(np.searchsorted(f, lo_hz, side="left")), int(np.searchsorted(f, hi_hz, side="right")) - 1
    maxima = _interior_maxima(p, lo, hi)
    if maxima.size == 0 or not np.any(p[maxima] > 0):
        return None
    order = maxima[np.argsort(-p[maxima], kind="stable")]
    k = int(order[0])
    band = p[lo: hi + 1]
    at_edge = bool(np.argmax(band) in (0, band.size - 1) and band.max() > p[k])
    width = _half_power(f, p, k, lo, hi)
    clear = bool(width is not None and p[k] >= 2.0 * np.median(band) and not at_edge)
    resonance = _Resonance(f, k, lo, hi, width)
    # no resonance is fitted where the band's highest value is at its edge: the peak found is
    # then a minor one, and the model's optimum can jump between far-apart frequencies on a
    # change in the last digit of the spectrum
    fitted = None if at_edge else resonance.fit(p, resonance.start(p, width))
    freq, zeta = (fitted[0], fitted[1]) if fitted else (_refine(f, p, k), None)
    # delete-a-group jackknife of the whole estimate (groups of consecutive segments, at most
    # _GROUPS of them), each time searched near the full peak
    df = float(f[1] - f[0])
    reach = max(2, int(np.ceil((width or 4 * df) / df)))
    groups = np.array_split(np.arange(K), min(K, _GROUPS))
    pseudo = []
    for g in groups:
        p_g = (p * K - S[g].sum(axis=0)) / (K - g.size)
        again = resonance.fit(p_g, fitted[2]) if fitted else None
        if again:
            pseudo.append(again[0])
            continue
        near = _interior_maxima(p_g, max(lo, k - reach), min(hi, k + reach))
        j = int(near[np.argmax(p_g[near])]) if near.size else k
        pseudo.append(_refine(f, p_g, j))
    pseudo = np.asarray(pseudo)
    G = len(groups)
    se = float(np.sqrt((G - 1) / G * np.sum((pseudo - pseudo.mean()) ** 2)))
    # the jackknife of overlapping segments runs short on broad peaks; a resonance of half-power
    # width w, seen through K averaged periodograms, cannot be located better than about w/(2√K)
    floor = 1.959963984540054 * (width or 0.0) / (2.0 * np.sqrt(K))
    uncertainty = float(max(stats.t.isf(0.025, G - 1) * se, floor, df / 2))
    nxt = [(_refine(f, p, int(j)), float(p[j])) for j in order[1: n_next + 1]]
    return SpectralPeak(freq, uncertainty, width, float(p[k]), df, K, at_edge, clear, nxt, zeta)
