"""Min/max envelopes: a million samples drawn as a few thousand, with every peak kept."""

from __future__ import annotations

import numpy as np


def minmax_envelope(t: np.ndarray, x: np.ndarray, *, n_bins: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """Reduce ``(t, x)`` to the minimum and maximum of each of ``n_bins`` equal-count bins.

    The result, drawn as a line, looks like the full record at any plot width below
    ``n_bins`` pixels: each bin contributes its lowest and highest sample, in time order, so
    no peak is lost. NaN samples are skipped; a bin of only NaN becomes a NaN (a gap in the line).
    Short records are returned unchanged.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.size <= 2 * n_bins:
        return t, x
    size = x.size // n_bins
    m = size * n_bins
    xb = x[:m].reshape(n_bins, size)
    tb = t[:m].reshape(n_bins, size)
    filled_lo = np.where(np.isnan(xb), np.inf, xb)
    filled_hi = np.where(np.isnan(xb), -np.inf, xb)
    i_lo, i_hi = filled_lo.argmin(axis=1), filled_hi.argmax(axis=1)
    rows = np.arange(n_bins)
    first, second = np.minimum(i_lo, i_hi), np.maximum(i_lo, i_hi)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    xx = np.column_stack([xb[rows, first], xb[rows, second]]).ravel()
    empty = np.repeat(np.isnan(xb).all(axis=1), 2)
    xx[empty] = np.nan
    return np.concatenate([tt, t[m:]]), np.concatenate([xx, x[m:]])
