"""Working through a long record in blocks: their size, and statistics that need the whole record.

A run is processed in blocks of rows whose size is set by the memory budget
(``pipeline.memory_mb``), never by the duration. Whatever needs the whole record is
computed from what the blocks pass on, exactly: a median by radix selection over repeated
passes, lagged cross-products by carrying the last samples of each block into the next.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

import numpy as np
from scipy import signal as sp_signal

#: Memory the libraries and the interpreter take whatever the run (measured on a one-minute run).
FIXED_MB = 420
#: Working copies of a block's columns a stage makes (read, intermediate results, written).
COPIES = 8
#: No block is shorter than this many rows (16 s at 260 Hz); a block size is a multiple of it.
MIN_ROWS = 4096


def block_rows(memory_mb: float, n_columns: int) -> int:
    """Rows per block so that ``n_columns`` float64 columns and their working copies fit ``memory_mb``.

    Below about ``FIXED_MB`` + 16 MB the blocks stay at their smallest, a few tens of seconds.
    """
    budget = max(memory_mb - FIXED_MB, 16) * 2**20
    rows = int(budget // (max(n_columns, 1) * 8 * COPIES))
    return max(MIN_ROWS, rows - rows % 4096)


def spans(n: int, block: int) -> list[tuple[int, int]]:
    """``[start, stop)`` of consecutive blocks covering ``n`` rows."""
    return [(a, min(a + block, n)) for a in range(0, max(n, 0), block)] or [(0, 0)]


def _keys(x: np.ndarray) -> np.ndarray:
    """Unsigned keys that sort as the floats do (no NaN)."""
    bits = np.ascontiguousarray(x, dtype=np.float64).view(np.uint64)
    neg = (bits >> np.uint64(63)).astype(bool)
    return np.where(neg, ~bits, bits | np.uint64(1 << 63))


def _from_key(key: int) -> float:
    top = 1 << 63
    bits = key ^ top if key & top else ~key & (2**64 - 1)
    return float(np.array([bits], dtype=np.uint64).view(np.float64)[0])


def _select(chunks: Callable[[], Iterable[np.ndarray]], k: int, gather: int) -> float:
    """The ``k``-th smallest (0-based) finite value over the chunks: each pass fixes 16 more bits of
    its key, until the values that share the fixed bits are few enough to sort."""
    prefix, fixed = 0, 0  # the wanted key's top ``fixed`` bits are those of ``prefix``
    while fixed < 64:
        shift = 64 - fixed - 16
        counts = np.zeros(1 << 16, dtype=np.int64)
        found: list[np.ndarray] | None = []
        n_in = 0
        for c in chunks():
            keys = _keys(c[np.isfinite(c)])
            if fixed:
                keys = keys[(keys >> np.uint64(64 - fixed)) == np.uint64(prefix >> (64 - fixed))]
            n_in += keys.size
            if found is not None:
                found = found + [keys] if n_in <= gather else None
            counts += np.bincount(((keys >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.int64),
                                  minlength=1 << 16)
        if found is not None:
            return _from_key(int(np.sort(np.concatenate(found))[k]))
        cum = np.cumsum(counts)
        d = int(np.searchsorted(cum, k, side="right"))
        k -= int(cum[d - 1]) if d else 0
        prefix |= d << shift
        fixed += 16
    return _from_key(prefix)


def _count(chunks: Callable[[], Iterable[np.ndarray]], gather: int) -> tuple[int, np.ndarray | None]:
    """The number of finite values over the chunks, and those values when there are at most ``gather``."""
    n, kept = 0, []
    for c in chunks():
        f = c[np.isfinite(c)]
        n += f.size
        if n <= gather:
            kept.append(f)
    return n, (np.concatenate(kept) if kept else np.empty(0)) if n <= gather else None


def quantile(chunks: Callable[[], Iterable[np.ndarray]], q: float, *, gather: int = 1 << 22) -> float:
    """``np.quantile`` (linear) of the finite values of every chunk, from the two order statistics around it."""
    n, held = _count(chunks, gather)
    if held is not None:
        return float(np.quantile(held, q)) if n else float("nan")
    h = (n - 1) * q
    lo = int(np.floor(h))
    a = _select(chunks, lo, gather)
    if lo + 1 >= n or h == lo:
        return a
    b = _select(chunks, lo + 1, gather)
    t = h - lo
    return float(b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t)  # numpy's own interpolation


def median(chunks: Callable[[], Iterable[np.ndarray]], *, gather: int = 1 << 22) -> float:
    """``np.median`` of the finite values of every chunk, exactly, holding at most ``gather`` of them.

    ``chunks`` is called once per pass and must give the same chunks each time. A record with
    at most ``gather`` finite values takes one pass; a longer one a few more (16 bits of the
    value's binary key are fixed per pass). NaN when there is no finite value.
    """
    n, held = _count(chunks, gather)
    if held is not None:
        return float(np.median(held)) if n else float("nan")
    upper = _select(chunks, n // 2, gather)
    if n % 2:
        return upper
    return float(np.mean([_select(chunks, n // 2 - 1, gather), upper]))


class LaggedProducts:
    """``Σ_n ref[n + k]·sig[n]`` for every lag ``|k| ≤ H`` over a series given in consecutive chunks.

    Each chunk's products with the last ``H`` samples before it are added, so the sums equal
    those over the whole series. Also keeps what a normalised correlation needs: the sums,
    sums of squares, and the first and last ``H`` samples of both series.
    """

    def __init__(self, max_lag: int) -> None:
        self.H = int(max_lag)
        self.lags = np.arange(-self.H, self.H + 1)
        self.products = np.zeros(self.lags.size)
        self.n = 0
        self.sums = np.zeros(2)
        self.squares = np.zeros(2)
        self._tail = (np.empty(0), np.empty(0))
        self._head: tuple[np.ndarray, np.ndarray] | None = None

    def add(self, ref: np.ndarray, sig: np.ndarray) -> None:
        ref, sig = np.asarray(ref, dtype=float), np.asarray(sig, dtype=float)
        if ref.size == 0:
            return
        t_ref, t_sig = self._tail
        ref_ext, sig_ext = np.concatenate([t_ref, ref]), np.concatenate([t_sig, sig])
        # the new pairs at each lag are those of the chunk with its carried tail, less those that lie
        # wholly in the tail (their later sample was in a chunk before): one correlation of the
        # extended series, where taking each direction's pairs apart took two
        self._add_pairs(ref_ext, sig_ext, +1)
        if t_ref.size:
            self._add_pairs(t_ref, t_sig, -1)
        self.n += ref.size
        self.sums += (ref.sum(), sig.sum())
        self.squares += (np.dot(ref, ref), np.dot(sig, sig))
        H = self.H
        if self._head is None or self._head[0].size < H:
            h = (np.empty(0), np.empty(0)) if self._head is None else self._head
            self._head = (np.concatenate([h[0], ref])[:H], np.concatenate([h[1], sig])[:H])
        self._tail = (ref_ext[-H:] if H else ref_ext[:0], sig_ext[-H:] if H else sig_ext[:0])

    def _add_pairs(self, ref: np.ndarray, sig: np.ndarray, sign: int) -> None:
        """``sign`` · ``Σ_n ref[n + k]·sig[n]`` into each lag's sum, for the lags these series reach."""
        z = sp_signal.correlate(ref, sig, mode="full", method="auto")  # z[sig.size - 1 + k] at lag k
        reach = min(self.H, ref.size - 1)
        k = np.arange(-reach, reach + 1)
        self.products[self.H + k] += sign * z[sig.size - 1 + k]

    def _partial_sums(self) -> tuple[np.ndarray, np.ndarray]:
        """Per lag, the sums of ``ref[n + k]`` and of ``sig[n]`` over the ``n`` that lag ``k`` pairs:
        the whole series' sums less the first or last ``|k|`` samples of each."""
        (h_ref, h_sig), (t_ref, t_sig) = self._head, self._tail

        def first(x):  # first[j]: the sum of x[:j]
            return np.concatenate([[0.0], np.cumsum(x)])

        def last(x):  # last[j]: the sum of the last j of x
            return np.concatenate([[0.0], np.cumsum(x[::-1])])

        k = np.minimum(np.abs(self.lags), self.n - 1)  # lags the series does not reach are left out by the caller
        later = self.lags >= 0  # ref is the later sample: ref[k:] with sig[:n-k]; else ref[:n+k] with sig[-k:]
        s_ref = self.sums[0] - np.where(later, first(h_ref)[np.minimum(k, h_ref.size)],
                                        last(t_ref)[np.minimum(k, t_ref.size)])
        s_sig = self.sums[1] - np.where(later, last(t_sig)[np.minimum(k, t_sig.size)],
                                        first(h_sig)[np.minimum(k, h_sig.size)])
        return s_ref, s_sig

    def covariances(self) -> np.ndarray:
        """``Σ (ref[n + k] − mean)(sig[n] − mean)`` per lag, with the whole series' means (not divided)."""
        mean = self.sums / self.n
        s_ref, s_sig = self._partial_sums()
        m = self.n - np.abs(self.lags)
        out = self.products - mean[1] * s_ref - mean[0] * s_sig + m * mean[0] * mean[1]
        return np.where(np.abs(self.lags) < self.n, out, np.nan)

    def correlation(self) -> np.ndarray:
        """The correlation of ``ref[n + k]`` with ``sig[n]`` per lag, as :func:`numpy.corrcoef` would
        normalise the whole series (global means and standard deviations), divided by each lag's overlap."""
        n = self.n
        mean = self.sums / n
        std = np.sqrt(np.maximum(self.squares / n - mean**2, 0.0))
        std = np.where(std > 0, std, 1.0)
        cov = self.covariances()
        out = np.where(np.isfinite(cov), cov / (std[0] * std[1]) / np.maximum(n - np.abs(self.lags), 1), -np.inf)
        return out


def carry_blocks(n: int, block: int, overlap: int) -> Iterator[tuple[int, int, int, int]]:
    """``(lo, a, b, hi)`` per block: the block's own rows ``[a, b)`` inside the rows read ``[lo, hi)``."""
    for a, b in spans(n, block):
        yield max(0, a - overlap), a, b, min(n, b + overlap)
