"""Peaks of |D| and the error coefficient CerrD of Eq. (31)."""

from __future__ import annotations

import numpy as np
from scipy import signal as sp_signal

from fieldtest.errors import SignalError


def largest_peaks(D: np.ndarray, *, sfreq_hz: float, n: int = 3, min_separation_s: float = 3.0,
                  valid: np.ndarray | None = None) -> np.ndarray:
    """Indices of the ``n`` largest local maxima of ``|D|``, at least ``min_separation_s`` apart.

    Samples where ``valid`` is False are never chosen. Returned in time order.
    """
    if n < 1:
        raise SignalError(f"n ({n}) must be at least 1")
    if min_separation_s < 0:
        raise SignalError(f"min_separation_s ({min_separation_s}) must not be negative")
    mag = np.abs(np.asarray(D, dtype=float))
    if valid is not None:
        mag = np.where(valid, mag, -np.inf)
    mag = np.where(np.isfinite(mag), mag, -np.inf)
    distance = max(1, int(round(min_separation_s * sfreq_hz)))
    idx, _ = sp_signal.find_peaks(mag, distance=distance)
    idx = idx[np.isfinite(mag[idx])]
    top = idx[np.argsort(mag[idx])[::-1][:n]]
    return np.sort(top)


def cerr(D_model: np.ndarray | float, D: np.ndarray | float) -> np.ndarray | float:
    """Error coefficient ``(D_i - D) / D`` (Eq. 31); NaN where D is 0."""
    D = np.asarray(D, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (np.asarray(D_model, dtype=float) - D) / D
    return np.where(D == 0, np.nan, out) if out.ndim else (float(out) if D != 0 else float("nan"))
