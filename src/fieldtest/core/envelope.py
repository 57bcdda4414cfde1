"""Min/max envelopes: a million samples drawn as a few thousand, with every peak kept."""

from __future__ import annotations

import numpy as np


class Envelope:
    """:func:`minmax_envelope` of a record of ``n_rows`` rows, built from consecutive blocks.

    Bins are fixed by row number. The rows of a bin that a block seam splits are carried
    to the next block, so each bin is reduced whole, as one row of a ``(bins, size)`` view:
    the result equals the envelope of the whole record, and memory is a few values per bin
    and at most one bin of carried rows, whatever the record's length.
    """

    def __init__(self, n_rows: int, *, n_bins: int = 1500) -> None:
        self.n_rows, self.n_bins = n_rows, n_bins
        self.raw = n_rows <= 2 * n_bins  # short records are kept as they are
        self.size = max(1, n_rows // n_bins)
        self.m = 0 if self.raw else self.size * n_bins  # rows in bins; those past it are kept as they are
        self._next = 0
        self._carry_t, self._carry_x = np.empty(0), np.empty(0)  # the first rows of a bin not yet complete
        self._bins: list[tuple[np.ndarray, ...]] = []  # (t, x) of each bin's first and second point, its finite
        self._tail_t: list[np.ndarray] = []
        self._tail_x: list[np.ndarray] = []

    def add(self, t: np.ndarray, x: np.ndarray, *, start: int) -> None:
        """Rows ``start, start + 1, ...`` of the record; each block starts where the one before ended."""
        if start != self._next:
            raise ValueError(f"an envelope's blocks follow each other: the next block starts at row {self._next}, "
                             f"not {start}")
        t, x = np.asarray(t, dtype=float), np.asarray(x, dtype=float)
        self._next += x.size
        binned = min(x.size, max(0, self.m - start))  # this block's rows that fall in bins
        if binned < x.size:
            self._tail_t.append(t[binned:])
            self._tail_x.append(x[binned:])
        if binned == 0:
            return
        if self._carry_x.size:
            t, x = np.concatenate([self._carry_t, t[:binned]]), np.concatenate([self._carry_x, x[:binned]])
        else:
            t, x = t[:binned], x[:binned]
        whole = x.size // self.size * self.size
        self._carry_t, self._carry_x = t[whole:].copy(), x[whole:].copy()
        if whole:
            self._reduce(t[:whole].reshape(-1, self.size), x[:whole].reshape(-1, self.size))

    def _reduce(self, t: np.ndarray, x: np.ndarray) -> None:
        """Whole bins, one per row: each one's lowest and highest sample (the first that reaches it), in time order."""
        nan = np.isnan(x)
        rows = np.arange(x.shape[0])
        lo = np.argmin(np.where(nan, np.inf, x), axis=1)  # argmin and argmax give the first extreme
        hi = np.argmax(np.where(nan, -np.inf, x), axis=1)
        first, second = np.minimum(lo, hi), np.maximum(lo, hi)
        self._bins.append((t[rows, first], x[rows, first], t[rows, second], x[rows, second], ~nan.all(axis=1)))

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """Times and values: each bin's lowest and highest sample in time order, then the rows past the last bin."""
        if self._carry_x.size:  # a record that ended short of its last bin: the rows of that bin reduced as they are
            carry_t, carry_x = self._carry_t[None, :], self._carry_x[None, :]
            self._carry_t, self._carry_x = np.empty(0), np.empty(0)
            self._reduce(carry_t, carry_x)
        tail_t = np.concatenate(self._tail_t) if self._tail_t else np.empty(0)
        tail_x = np.concatenate(self._tail_x) if self._tail_x else np.empty(0)
        if self.raw or not self._bins:
            return tail_t, tail_x
        t1, x1, t2, x2, finite = (np.concatenate(parts) for parts in zip(*self._bins, strict=True))
        tt = np.column_stack([t1, t2]).ravel()
        xx = np.column_stack([x1, x2]).ravel()
        xx[np.repeat(~finite, 2)] = np.nan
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
