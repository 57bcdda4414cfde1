"""Min/max envelopes: a million samples drawn as a few thousand, with every peak kept."""

from __future__ import annotations

import numpy as np


class Envelope:
    """:func:`minmax_envelope` of a record of ``n_rows`` rows, built from consecutive blocks.

    Bins are fixed by row number, so a bin split by a block seam is joined: the result equals
    the envelope of the whole record, and memory is two values per bin whatever its length.
    """

    def __init__(self, n_rows: int, *, n_bins: int = 1500) -> None:
        self.n_rows, self.n_bins = n_rows, n_bins
        self.raw = n_rows <= 2 * n_bins  # short records are kept as they are
        self.size = max(1, n_rows // n_bins)
        self.m = 0 if self.raw else self.size * n_bins
        shape = 0 if self.raw else n_bins
        self._lo = [np.full(shape, np.inf), np.full(shape, -1, dtype=np.int64), np.full(shape, np.nan),
                    np.full(shape, np.nan)]  # filled value, row, x, t of each bin's lowest
        self._hi = [np.full(shape, -np.inf), np.full(shape, -1, dtype=np.int64), np.full(shape, np.nan),
                    np.full(shape, np.nan)]
        self._finite = np.zeros(shape, dtype=bool)
        self._tail_t: list[np.ndarray] = []
        self._tail_x: list[np.ndarray] = []

    def add(self, t: np.ndarray, x: np.ndarray, *, start: int) -> None:
        """Rows ``start, start + 1, ...`` of the record."""
        t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
        rows = start + np.arange(x.size)
        tail = rows >= self.m
        if tail.any():
            self._tail_t.append(t[tail])
            self._tail_x.append(x[tail])
        if self.raw or tail.all():
            return
        t, x, rows = t[~tail], x[~tail], rows[~tail]
        bins = rows // self.size
        starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
        ids = bins[starts]
        nan = np.isnan(x)
        self._finite[ids] |= np.logical_or.reduceat(~nan, starts)
        for acc, filled, better in ((self._lo, np.where(nan, np.inf, x), np.less),
                                    (self._hi, np.where(nan, -np.inf, x), np.greater)):
            best = (np.minimum if acc is self._lo else np.maximum).reduceat(filled, starts)
            # the first row of each bin's part that reaches its extreme
            hit = np.flatnonzero(filled == np.repeat(best, np.diff(np.r_[starts, x.size])))
            first = hit[np.searchsorted(hit, starts)]
            take = better(best, acc[0][ids]) | (acc[1][ids] < 0)
            k = ids[take]
            acc[0][k], acc[1][k], acc[2][k], acc[3][k] = best[take], rows[first[take]], x[first[take]], t[first[take]]

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """Times and values: each bin's lowest and highest sample in time order, then the rows past the last bin."""
        tail_t = np.concatenate(self._tail_t) if self._tail_t else np.empty(0)
        tail_x = np.concatenate(self._tail_x) if self._tail_x else np.empty(0)
        if self.raw:
            return tail_t, tail_x
        lo_first = self._lo[1] <= self._hi[1]
        tt = np.column_stack([np.where(lo_first, self._lo[3], self._hi[3]),
                              np.where(lo_first, self._hi[3], self._lo[3])]).ravel()
        xx = np.column_stack([np.where(lo_first, self._lo[2], self._hi[2]),
                              np.where(lo_first, self._hi[2], self._lo[2])]).ravel()
        xx[np.repeat(~self._finite, 2)] = np.nan
        return np.concatenate([tt, tail_t]), np.concatenate([xx, tail_x])


def minmax_envelope(t: np.ndarray, x: np.ndarray, *, n_bins: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    """Reduce ``(t, x)`` to the minimum and maximum of each of ``n_bins`` equal-count bins.

    The result, drawn as a line, looks like the full record at any plot width below
    ``n_bins`` pixels: each bin contributes its lowest and highest sample, in time order, so
    no peak is lost. NaN samples are skipped; a bin of only NaN becomes a NaN (a gap in the line).
    Short records are returned unchanged.
    """
    envelope = Envelope(np.size(x), n_bins=n_bins)
    envelope.add(t, x, start=0)
    return envelope.result()
