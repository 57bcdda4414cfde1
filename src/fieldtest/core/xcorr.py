"""Clock sync by cross-correlation of D with the posture, and the physical lag of D behind it.

D is a combination of roll and lateral, each with its own phase, so the offset is where a
least-squares combination of all posture signals explains D best; windows along the record
give the drift and the offset's standard error (docs/signal.md). On a common clock (after a
pulse), the same correlation gives the lag of D behind the posture.
"""

from __future__ import annotations

import numpy as np
from scipy import signal as sp_signal

from fieldtest.core.blocks import LaggedProducts
from fieldtest.core.dsp import lowpass
from fieldtest.core.sync import ClockMap, line_se
from fieldtest.errors import SyncError


def _uniform(t: np.ndarray, x: np.ndarray, fs: float) -> tuple[float, np.ndarray]:
    """Linear interpolation onto a uniform grid from t[0] (only for correlation, never for output)."""
    grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * fs)) + 1) / fs
    finite = np.isfinite(x)
    return float(t[0]), np.interp(grid, t[finite], x[finite])


def _xcorr_lag(ref: np.ndarray, sig: np.ndarray, lags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised correlation of ``ref[n + k]`` with ``sig[n]`` for each lag ``k`` in ``lags``."""
    r = (ref - ref.mean()) / (ref.std() or 1.0)
    s = (sig - sig.mean()) / (sig.std() or 1.0)
    full = sp_signal.correlate(r, s, mode="full", method="fft")
    all_lags = sp_signal.correlation_lags(r.size, s.size, mode="full")
    overlap = np.minimum(r.size, s.size + all_lags) - np.maximum(0, all_lags)
    idx = lags - all_lags[0]
    ok = (idx >= 0) & (idx < full.size)
    out = np.full(lags.size, -np.inf)
    out[ok] = full[idx[ok]] / np.maximum(overlap[idx[ok]], 1)
    return lags, out


def _refine_peak(c: np.ndarray, k: int) -> float:
    if 0 < k < c.size - 1 and np.all(np.isfinite(c[k - 1 : k + 2])):
        a, b, d = c[k - 1 : k + 2]
        denom = a - 2 * b + d
        if denom < 0:
            return float(0.5 * (a - d) / denom)
    return 0.0


def best_lag(ref_t0: float, ref: np.ndarray, sig_t0: float, sig: np.ndarray, *, fs: float, center_s: float,
             half_width_s: float, tie: float = 0.0) -> tuple[float, float, bool]:
    """Offset ``o`` maximising the correlation of ``ref(t)`` with ``sig(t − o)``, within a window.

    ``ref`` starts at ``ref_t0`` and ``sig`` at ``sig_t0``, both sampled at ``fs``. Local maxima
    within ``tie`` (a fraction) of the highest count as equally good, and the one nearest
    ``center_s`` wins: a periodic signal correlates equally well a whole period away.

    Returns
    -------
    offset_s, peak, ambiguous
        The offset (refined between samples), the peak correlation, and whether rival peaks
        more than a second away were as good.
    """
    k0 = (center_s + sig_t0 - ref_t0) * fs
    half = max(1, int(np.ceil(half_width_s * fs)))
    lags = np.arange(int(np.floor(k0)) - half, int(np.ceil(k0)) + half + 1)
    lags, c = _xcorr_lag(ref, sig, lags)
    offset, peak, ambiguous = pick_lag(lags, c, k0=k0, fs=fs, tie=tie)
    return offset + ref_t0 - sig_t0, peak, ambiguous


def pick_lag(lags: np.ndarray, c: np.ndarray, *, k0: float, fs: float, tie: float = 0.0) -> tuple[float, float, bool]:
    """The lag (s, refined between samples) of the best correlation ``c`` at ``lags`` (see :func:`best_lag`)."""
    top = float(np.max(c))
    peaks, _ = sp_signal.find_peaks(np.where(np.isfinite(c), c, -1e9))
    good = peaks[c[peaks] >= top - tie * abs(top)] if peaks.size else np.array([int(np.argmax(c))])
    if good.size == 0:
        good = np.array([int(np.argmax(c))])
    k = int(good[np.argmin(np.abs(lags[good] - k0))])
    ambiguous = bool(np.any(np.abs(lags[good] - lags[k]) > fs))
    frac = _refine_peak(c, k)
    return float((lags[k] + frac) / fs), float(c[k]), ambiguous


def sync_by_xcorr(t_w: np.ndarray, D: np.ndarray, t_p: np.ndarray, posture: dict[str, np.ndarray], *,
                  coarse_offset_s: float, search_s: float, sfreq_hz: float, cutoff_hz: float = 2.0,
                  window_s: float = 60.0, min_windows: int = 4, max_drift_ppm: float = 200.0) -> ClockMap:
    """Offset (and drift, on long records) from the cross-correlation of D with posture.

    D and each posture signal are low-passed at ``cutoff_hz``. Each posture signal is
    correlated with D over ``coarse_offset_s ± search_s``, and the strongest gives a first
    offset. Because D is a combination of roll and lateral with different phases, the offset
    is then refined (±0.5 s) to where a least-squares combination of all posture signals
    explains D best (:func:`explained_lag`). Then ``window_s`` windows along the record are
    refined again near that offset, and a line through their offsets gives the drift, when at
    least ``min_windows`` windows agree.

    Raises
    ------
    SyncError
        When the record is too short, or no posture signal correlates with D.
    """
    fs = sfreq_hz
    if t_w.size < 8 * fs or t_p.size < 8 * fs:
        raise SyncError("records shorter than 8 s cannot be synchronised by cross-correlation")
    w0, d_u = _uniform(t_w, D, fs)
    d_u = lowpass(d_u, sfreq_hz=fs, cutoff_hz=cutoff_hz)
    uniform = {}
    best = None
    for name, values in posture.items():
        p0, p_u = _uniform(t_p, values, fs)
        uniform[name] = p_u = lowpass(p_u, sfreq_hz=fs, cutoff_hz=cutoff_hz)
        # coarse pass at about 26 Hz, then a fine pass at the full rate
        step = max(1, int(fs // 26))
        off, _, ambiguous = best_lag(w0, d_u[::step], p0, p_u[::step], fs=fs / step, center_s=coarse_offset_s,
                                     half_width_s=search_s, tie=0.02)
        off, corr, _ = best_lag(w0, d_u, p0, p_u, fs=fs, center_s=off, half_width_s=2 * step / fs)
        if best is None or corr > best[2]:
            best = (name, off, corr, ambiguous)
    name, offset, corr, ambiguous = best
    if not corr > 0.3:
        raise SyncError(f"D does not correlate with posture within ±{search_s:g} s of the start-stamp offset "
                        f"(best correlation {corr:.2f}, with {name})")
    # D is a combination of the posture signals, each with its own phase, so no single signal
    # pins the offset: refine it to where a linear combination of all of them explains D best.
    X = np.column_stack(list(uniform.values()))
    offset, corr = explained_lag(w0, d_u, p0, X, fs=fs, center_s=offset, half_width_s=0.5)
    name = "+".join(uniform)
    warnings, drift, quality, se = [], 0.0, corr, {}
    if ambiguous:
        warnings.append(f"cross-correlation is ambiguous (the motion is nearly periodic): peaks more than 1 s apart "
                        f"match equally well; the one nearest the expected {coarse_offset_s:.3f} s was taken "
                        f"({offset:.3f} s)")
    duration = t_p[-1] - t_p[0]
    n_win = int(duration // window_s)
    details = {"signal": name, "correlation": corr, "windows": 0}
    if n_win >= min_windows:
        centers, offs, cors = _windows(w0, d_u, p0, X, fs=fs, center_s=offset, length_s=window_s, count=n_win)
        good = cors > 0.5
        details["windows"] = int(good.sum())
        if good.sum() >= min_windows:
            slope, intercept = np.polyfit(centers[good], offs[good], 1)
            if abs(slope) * 1e6 <= max_drift_ppm:
                drift, offset = slope * 1e6, intercept
                quality = float(np.mean(cors[good]))
                se = line_se(offs[good] - (intercept + slope * centers[good]))
            else:
                warnings.append(f"drift from windowed correlation ({slope * 1e6:.0f} ppm) exceeds ±{max_drift_ppm:g} ppm; "
                                "using zero drift")
        else:
            warnings.append("too few windows correlate well to measure the drift; using zero drift")
    else:
        warnings.append(f"record shorter than {min_windows} windows of {window_s:g} s: drift not measured, set to 0")
        # the drift needs long windows; the offset's uncertainty can still be read off shorter ones
        centers, offs, cors = _windows(w0, d_u, p0, X, fs=fs, center_s=offset, length_s=duration / min_windows,
                                       count=min_windows)
        good = cors > 0.5
    if not se and good.sum() >= 3:
        # no drift line through the windows: their wander about their mean is the uncertainty
        # (it includes what an unmeasured drift does along the record)
        se = line_se(offs[good] - offs[good].mean(), fitted=1)
    # t_w = offset + (1 + drift)·t_p: the windows measured offset at each centre, o(c) = a + d·c.
    return ClockMap("xcorr", float(offset), float(drift), float(np.clip(quality, 0.0, 1.0)), **se,
                    details=details, warnings=warnings)


def _windows(w0: float, d_u: np.ndarray, p0: float, X: np.ndarray, *, fs: float, center_s: float, length_s: float,
             count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres, offsets and correlations of :func:`explained_lag` on ``count`` windows of ``length_s``."""
    centers, offs, cors = [], [], []
    m = int(length_s * fs)
    for i in range(count):
        try:
            o, c = explained_lag(w0, d_u, p0, X, fs=fs, center_s=center_s, half_width_s=0.3, span=(i * m, (i + 1) * m))
        except SyncError:
            continue
        centers.append(p0 + (i + 0.5) * m / fs)
        offs.append(o)
        cors.append(c)
    return np.asarray(centers), np.asarray(offs), np.asarray(cors)


def explained_lag(ref_t0: float, ref: np.ndarray, sig_t0: float, X: np.ndarray, *, fs: float, center_s: float,
                  half_width_s: float, span: tuple[int, int] | None = None) -> tuple[float, float]:
    """Offset ``o`` at which a linear combination of the columns of ``X`` explains ``ref`` best.

    ``ref(t)`` starts at ``ref_t0``; the posture signals ``X[:, i](t − o)`` start at ``sig_t0``;
    both are sampled at ``fs``. For each candidate lag the least-squares fit of ref on X (with
    an intercept) is solved through the normal equations, its cross-products all taken at once
    by correlation. ``span`` restricts the posture samples used (a window along the record).

    Returns
    -------
    offset_s, r
        The offset, refined between samples, and the multiple correlation coefficient there.

    Raises
    ------
    SyncError
        When the span is too short for the search.
    """
    k0 = int(round((center_s + sig_t0 - ref_t0) * fs))  # posture sample n sits at ref sample n + k0
    h = max(1, int(np.ceil(half_width_s * fs)))
    a, b = span or (0, X.shape[0])
    a, b = max(a, h - k0, 0), min(b, ref.size - k0 - h, X.shape[0])
    n = b - a
    if n < 20 * X.shape[1] or n < 2 * fs:
        raise SyncError(f"too little overlap ({max(n, 0) / fs:.1f} s) to correlate D with posture")
    Xs = X[a:b] - X[a:b].mean(axis=0)
    gram_inv = np.linalg.pinv(Xs.T @ Xs)
    seg = ref[a + k0 - h : b + k0 + h]
    cross = np.stack([sp_signal.correlate(seg, Xs[:, i], mode="valid", method="fft") for i in range(Xs.shape[1])])
    c1 = np.concatenate([[0.0], np.cumsum(seg)])
    c2 = np.concatenate([[0.0], np.cumsum(seg * seg)])
    j = np.arange(2 * h + 1)
    s1, s2 = c1[j + n] - c1[j], c2[j + n] - c2[j]
    var = s2 - s1 * s1 / n
    r2 = np.einsum("ij,ik,kj->j", cross, gram_inv, cross) / np.where(var > 0, var, np.inf)
    best = int(np.argmax(r2))
    frac = _refine_peak(r2, best)
    offset = (k0 - h + best + frac) / fs + ref_t0 - sig_t0
    return float(offset), float(np.sqrt(max(r2[best], 0.0)))


#: Largest lag of D behind the posture that :func:`physical_lag` searches.
MAX_PHYSICAL_LAG_S = 0.5


def lag_products(*, sfreq_hz: float) -> LaggedProducts:
    """An accumulator of D against a posture signal for :func:`lag_from`, over ±``MAX_PHYSICAL_LAG_S``."""
    return LaggedProducts(max(1, int(np.ceil(MAX_PHYSICAL_LAG_S * sfreq_hz))))


def lag_from(products: LaggedProducts, *, sfreq_hz: float) -> float:
    """Lag of D (``ref``) behind a posture signal (``sig``) accumulated in ``products`` (s); negative when D leads."""
    return pick_lag(products.lags, products.correlation(), k0=0.0, fs=sfreq_hz)[0]


def physical_lag(D: np.ndarray, proxy: np.ndarray, *, sfreq_hz: float) -> float:
    """Lag of D behind a posture signal on a common clock (s); negative when D leads."""
    products = lag_products(sfreq_hz=sfreq_hz)
    products.add(D, proxy)
    return lag_from(products, sfreq_hz=sfreq_hz)
