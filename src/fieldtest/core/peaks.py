"""Peaks of |D| and the error coefficient CerrD of Eq. (31)."""

from __future__ import annotations

import numpy as np
from scipy import signal as sp_signal

from fieldtest.errors import SignalError

#: Rows a block reads beyond its own so a local maximum at its edge is judged by its neighbours.
PEAK_OVERLAP = 64


class PeakFinder:
    """The ``n`` largest local maxima of ``|D|``, at least ``min_separation_s`` apart, over blocks.

    Each block gives its local maxima. The highest candidates are kept (never fewer than the
    answer needs): a lower maximum can never suppress a higher one, so the separation rule
    applied to all maxima above the lowest one kept gives exactly what it gives on the whole
    record. When too few survive it, :meth:`indices` says so and the caller passes again with
    room for more.
    """

    def __init__(self, *, sfreq_hz: float, n: int = 3, min_separation_s: float = 3.0, keep: int | None = None) -> None:
        if n < 1:
            raise SignalError(f"n ({n}) must be at least 1")
        if min_separation_s < 0:
            raise SignalError(f"min_separation_s ({min_separation_s}) must not be negative")
        self.n, self.distance = n, max(1, int(round(min_separation_s * sfreq_hz)))
        self.keep = keep or 200 * n
        self._pos, self._mag = np.empty(0, dtype=np.int64), np.empty(0)
        self.truncated = False

    def add(self, D: np.ndarray, *, start: int, valid: np.ndarray | None = None, own: tuple[int, int] | None = None
            ) -> None:
        """The block ``D`` whose first row is row ``start``; only maxima in rows ``own`` (absolute) count."""
        mag = np.abs(np.asarray(D, dtype=float))
        if valid is not None:
            mag = np.where(valid, mag, -np.inf)
        mag = np.where(np.isfinite(mag), mag, -np.inf)
        idx, _ = sp_signal.find_peaks(mag)
        idx = idx[np.isfinite(mag[idx])]
        pos = idx + start
        if own is not None:
            inside = (pos >= own[0]) & (pos < own[1])
            idx, pos = idx[inside], pos[inside]
        self._pos, self._mag = np.concatenate([self._pos, pos]), np.concatenate([self._mag, mag[idx]])
        if self._mag.size > 2 * self.keep:
            self._prune()

    def _prune(self) -> None:
        top = np.argsort(-self._mag, kind="stable")[: self.keep]
        self.truncated |= top.size < self._mag.size
        top.sort()
        self._pos, self._mag = self._pos[top], self._mag[top]

    def indices(self) -> np.ndarray | None:
        """Row indices of the largest separated maxima, in time order; None when more candidates are needed."""
        if self._mag.size > self.keep:
            self._prune()
        order = np.argsort(self._pos, kind="stable")
        pos, mag = self._pos[order], self._mag[order]
        kept = np.ones(pos.size, dtype=bool)
        for j in np.argsort(mag, kind="stable")[::-1]:  # highest first, as scipy's find_peaks(distance=...)
            if not kept[j]:
                continue
            lo, hi = np.searchsorted(pos, pos[j] - self.distance, side="right"), np.searchsorted(
                pos, pos[j] + self.distance, side="left")
            kept[lo:hi] = False
            kept[j] = True
        pos, mag = pos[kept], mag[kept]
        if pos.size < self.n and self.truncated:
            return None
        top = pos[np.argsort(mag, kind="stable")[::-1][: self.n]]
        return np.sort(top)


def largest_peaks(D: np.ndarray, *, sfreq_hz: float, n: int = 3, min_separation_s: float = 3.0,
                  valid: np.ndarray | None = None) -> np.ndarray:
    """Indices of the ``n`` largest local maxima of ``|D|``, at least ``min_separation_s`` apart.

    Samples where ``valid`` is False are never chosen. Returned in time order.
    """
    finder = PeakFinder(sfreq_hz=sfreq_hz, n=n, min_separation_s=min_separation_s, keep=max(np.size(D), 1))
    finder.add(D, start=0, valid=valid)
    return finder.indices()


def cerr(D_model: np.ndarray | float, D: np.ndarray | float) -> np.ndarray | float:
    """Error coefficient ``(D_i - D) / D`` (Eq. 31); NaN where D is 0."""
    D = np.asarray(D, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (np.asarray(D_model, dtype=float) - D) / D
    return np.where(D == 0, np.nan, out) if out.ndim else (float(out) if D != 0 else float("nan"))
