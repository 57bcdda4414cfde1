"""Despiking and resampling onto a uniform grid, with invalid samples marked, never invented."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from fieldtest.errors import SignalError

_MAD_TO_SIGMA = 1.4826


def hampel(x: np.ndarray, *, half_window: int = 5, n_sigma: float = 6.0, min_deviation: float = 0.0
           ) -> tuple[np.ndarray, np.ndarray]:
    """Hampel filter: replace samples far from their rolling median by that median.

    A sample is a spike when it is more than ``n_sigma`` robust standard deviations
    (1.4826·MAD of its window) *and* more than ``min_deviation`` from the window's median.
    The second condition keeps quiet stretches, where the MAD is tiny, from flagging noise.

    Returns
    -------
    cleaned, spikes
        A new array, and the boolean mask of the samples that were replaced.
    """
    if half_window < 1:
        raise SignalError(f"half_window ({half_window}) must be at least 1")
    x = np.asarray(x, dtype=float)
    size = 2 * half_window + 1
    med = ndimage.median_filter(x, size=size, mode="nearest")
    dev = np.abs(x - med)
    # Only a sample beyond min_deviation can be a spike, so the local MAD is needed at those
    # samples alone: a handful, not the whole record (this halves the filter's cost).
    spikes = np.zeros(x.size, dtype=bool)
    candidates = np.flatnonzero(dev > min_deviation)
    if candidates.size:
        if candidates.size > x.size // 10:
            mad = ndimage.median_filter(dev, size=size, mode="nearest")[candidates]
        else:
            padded = np.pad(dev, half_window, mode="edge")
            windows = np.lib.stride_tricks.sliding_window_view(padded, size)[candidates]
            mad = np.median(windows, axis=1)
        spikes[candidates] = dev[candidates] > n_sigma * _MAD_TO_SIGMA * mad
    return np.where(spikes, med, x), spikes


def uniform_grid(start_s: float, end_s: float, *, sfreq_hz: float) -> np.ndarray:
    """Times ``start, start + 1/f, ...`` not beyond ``end`` (the grid is anchored at whole sample steps)."""
    first, n = grid_span(start_s, end_s, sfreq_hz=sfreq_hz)
    return np.arange(first, first + n) / sfreq_hz


def grid_span(start_s: float, end_s: float, *, sfreq_hz: float) -> tuple[float, int]:
    """The first grid time in sample steps and the number of grid points of :func:`uniform_grid`.

    Grid point ``i`` is at ``(first + i) / sfreq_hz``: a block of it is built on its own,
    exactly as the whole grid would give it.
    """
    if end_s <= start_s:
        raise SignalError(f"the grid is empty: end ({end_s:g} s) is not after start ({start_s:g} s)")
    first = float(np.ceil(start_s * sfreq_hz - 1e-9))
    last = float(np.floor(end_s * sfreq_hz + 1e-9))
    return first, int(last - first) + 1


def resample(t: np.ndarray, columns: dict[str, np.ndarray], grid: np.ndarray, *, max_gap_s: float
             ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Linear interpolation of ``columns`` (sampled at increasing times ``t``) onto ``grid``.

    A grid point is valid only when it lies inside the record and the two samples around it
    are at most ``max_gap_s`` apart, so no value is interpolated across a longer gap.
    Non-finite input samples invalidate the grid points next to them. Invalid grid points
    are NaN in every output column.

    Returns
    -------
    resampled, valid
    """
    t = np.asarray(t, dtype=float)
    # the interpolation weights depend on the times only: find them once for every column
    left = np.clip(np.searchsorted(t, grid, side="right") - 1, 0, t.size - 2)  # t[left] <= g < t[left + 1]
    right = left + 1
    span = t[right] - t[left]
    weight = (grid - t[left]) / span
    at_left, at_right = grid == t[left], grid == t[right]
    hits = np.flatnonzero(at_left | at_right)  # a grid point on a sample needs only that sample
    hit_source = np.where(at_left, left, right)[hits]
    inside = (grid >= t[0]) & (grid <= t[-1])
    valid = inside & ((span <= max_gap_s + 1e-12) | at_left | at_right)
    out = {}
    for name, values in columns.items():
        v = np.asarray(values, dtype=float)
        lo = v[left]
        with np.errstate(invalid="ignore"):  # non-finite next to a non-finite sample
            y = lo + weight * (v[right] - lo)
        y[hits] = v[hit_source]
        valid &= np.isfinite(y)
        out[name] = y
    for y in out.values():
        np.copyto(y, np.nan, where=~valid)
    return out, valid


def bridge_limit_s(t: np.ndarray, max_gap_samples: int) -> float:
    """The longest span between two samples of ``t`` that :func:`resample` may interpolate across.

    Up to ``max_gap_samples`` missing samples are bridged, counted in the source's own
    sample steps (its median step), so a 50 Hz camera and a 260 Hz DAQ both lose exactly
    the gaps they really have. Half a step more allows for jitter.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return 0.0
    return bridge_span_s(float(np.median(np.diff(t))), max_gap_samples)


def bridge_span_s(median_step_s: float, max_gap_samples: int) -> float:
    """:func:`bridge_limit_s` from a source's median step (for a record read in blocks)."""
    return (max_gap_samples + 1.5) * median_step_s


def segments(valid: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` index pairs of the runs of True in ``valid``."""
    v = np.concatenate([[False], np.asarray(valid, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(v.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def bridge(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Straight lines across invalid stretches, from the valid samples either side (a new array).

    For spectra only: a gap's own samples are never used, and a slow signal is distorted far
    less by a line across a short gap than by zero-filling it. Fits never see bridged samples.
    """
    valid = np.asarray(valid, dtype=bool)
    if valid.sum() < 2:
        raise SignalError(f"only {int(valid.sum())} valid sample(s); at least 2 are needed")
    x = np.asarray(x, dtype=float)
    out = x.copy()
    gaps = np.flatnonzero(~valid)  # only these are computed: a valid sample is its own value
    out[gaps] = np.interp(gaps, np.flatnonzero(valid), x[valid])
    return out
