"""What the stages share to work through a run in blocks: sources read around a grid block,
and zero-phase low-passes whose block seams change nothing."""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
from collections import Counter
from collections.abc import Callable, Iterator

import numpy as np
from scipy import signal as sp_signal

from fieldtest.core import indices
from fieldtest.core.blocks import carry_blocks, median
from fieldtest.core.clean import bridge_span_s, hampel, resample
from fieldtest.core.dsp import butter_lowpass_sos, lowpass_valid
from fieldtest.core.signals import TIME_COLUMN
from fieldtest.io.blocks import TableReader
from fieldtest.stages.params import SyncParams

#: Rows between the entries of a source's sparse time index.
_INDEX_STEP = 4096
#: A filter has settled when its impulse response has fallen below this share of its peak.
_SETTLED = 1e-13


@functools.lru_cache(maxsize=32)
def settle_rows(*, sfreq_hz: float, cutoff_hz: float, order: int) -> int:
    """Samples after which the low-pass's impulse response is below ``_SETTLED`` of its peak.

    A block read this many samples (plus the edge trim) beyond its own rows on either side
    is filtered, forward and backward, exactly as the whole record would be to that level.
    """
    sos = butter_lowpass_sos(sfreq_hz=sfreq_hz, cutoff_hz=cutoff_hz, order=order)
    n = int(4 * sfreq_hz / cutoff_hz * order) + 64
    while True:
        impulse = np.zeros(n)
        impulse[0] = 1.0
        h = np.abs(sp_signal.sosfilt(sos, impulse))
        above = np.flatnonzero(h > _SETTLED * h.max())
        if above[-1] < n - 1:
            return int(above[-1]) + 1
        n *= 2


def lowpass_overlap(*, sfreq_hz: float, cutoffs: list[float], order: int, edge_s: float) -> int:
    """Rows each block reads beyond its own for :func:`lowpassed_blocks`."""
    settle = max(settle_rows(sfreq_hz=sfreq_hz, cutoff_hz=c, order=order) for c in cutoffs)
    return settle + int(round(edge_s * sfreq_hz)) + 2


#: Rows a block needs before its columns are filtered on several threads. Below it (a few
#: minutes at 260 Hz) the threads' hand-overs cost more than the filtering they share:
#: measured, the filter stage of 8 one-minute runs took 25 % longer on two threads.
THREADED_ROWS = 2**16


def lowpassed_blocks(reader: TableReader, cutoffs: dict[str, float], *, block: int, sfreq_hz: float, order: int = 4,
                     edge_s: float = 0.0, extra: tuple[str, ...] = (), threads: int = 1
                     ) -> Iterator[tuple[int, int, dict[str, np.ndarray], dict[str, np.ndarray],
                                         dict[str, np.ndarray]]]:
    """Each block's rows ``[a, b)``, its columns low-passed (:func:`lowpass_valid`) with their
    valid masks, and the ``extra`` columns (plus ``time_s`` and ``valid``) as read.

    Every block is filtered over its rows and an overlap either side, so a valid stretch that
    crosses a seam is filtered as one: the result equals the whole-record filter (to 1e-13 of
    full scale, the settling of the filter). With ``threads`` > 1 and blocks of at least
    :data:`THREADED_ROWS` rows, that many columns are filtered at once (scipy's filter loop
    releases the GIL); each column's result is the same.
    """
    overlap = lowpass_overlap(sfreq_hz=sfreq_hz, cutoffs=list(cutoffs.values()), order=order, edge_s=edge_s)
    long = min(reader.n_rows, block + 2 * overlap) >= THREADED_ROWS
    with column_threads(threads if long else 1) as map_columns:
        for lo, a, b, hi in carry_blocks(reader.n_rows, block, overlap):
            cols = reader.read([TIME_COLUMN, "valid", *cutoffs, *(c for c in extra if c not in cutoffs)], lo, hi)
            valid = cols["valid"].astype(bool)

            def one(name: str, cutoff: float):  # mapped within this block's iteration
                y, keep = lowpass_valid(cols[name], valid & np.isfinite(cols[name]), sfreq_hz=sfreq_hz,
                                        cutoff_hz=cutoff, order=order, edge_s=edge_s)
                return y[a - lo: b - lo], keep[a - lo: b - lo]

            done = dict(zip(cutoffs, map_columns(one, cutoffs, cutoffs.values()), strict=True))
            filtered = {name: y for name, (y, _) in done.items()}
            ok = {name: keep for name, (_, keep) in done.items()}
            plain = {k: v[a - lo: b - lo] for k, v in cols.items() if k in (TIME_COLUMN, "valid", *extra)}
            yield a, b, filtered, ok, plain


@contextlib.contextmanager
def column_threads(threads: int) -> Iterator[Callable[..., Iterator]]:
    """A ``map`` over independent columns: the built-in one for one thread, else a pool of ``threads``.

    Results come back in the order of the columns, whatever order they finish in.
    """
    if threads <= 1:
        yield map
        return
    with concurrent.futures.ThreadPoolExecutor(max_workers=threads, thread_name_prefix="fieldtest-column") as pool:
        yield pool.map


class Source:
    """An ingest table on the wheelset clock, read in the row ranges a grid block needs."""

    def __init__(self, reader: TableReader, *, block: int, to_wheelset: Callable[[np.ndarray], np.ndarray] | None = None
                 ) -> None:
        self.reader, self.block, self.n = reader, block, reader.n_rows
        self._map = to_wheelset or (lambda t: t)
        marks = []
        for _, t in reader.column_blocks(TIME_COLUMN, block):
            marks.append(self._map(t[::_INDEX_STEP]))  # block is a multiple of the index step
        self._marks = np.concatenate(marks) if marks else np.empty(0)
        first = self.read([TIME_COLUMN], 0, 1)[TIME_COLUMN]
        last = self.read([TIME_COLUMN], self.n - 1, self.n)[TIME_COLUMN]
        self.first_s, self.last_s = float(first[0]), float(last[0])

    def read(self, columns: list[str], start: int, stop: int) -> dict[str, np.ndarray]:
        """Rows ``[start, stop)``, with ``time_s`` on the wheelset clock."""
        out = self.reader.read(columns, start, stop)
        if TIME_COLUMN in out:
            out[TIME_COLUMN] = self._map(out[TIME_COLUMN])
        return out

    def rows_around(self, t0: float, t1: float) -> tuple[int, int]:
        """``[i, j)``: the rows from the last sample at or before ``t0`` to the first at or after ``t1``."""
        lo = max(0, int(np.searchsorted(self._marks, t0, side="right")) - 1) * _INDEX_STEP
        hi = min(self.n, (int(np.searchsorted(self._marks, t1, side="left")) + 1) * _INDEX_STEP)
        t = self.read([TIME_COLUMN], lo, hi)[TIME_COLUMN]
        i = lo + max(0, int(np.searchsorted(t, t0, side="right")) - 1)
        j = lo + min(t.size, int(np.searchsorted(t, t1, side="left")) + 1)
        return i, j

    def blocks(self, columns: list[str]) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """``(start, columns)`` of consecutive blocks of rows, each with one more row (for steps across seams)."""
        for a in range(0, self.n, self.block):
            yield a, self.read(columns, a, min(self.n, a + self.block + 1))

    @functools.cached_property
    def median_step(self) -> float:
        """The median sample step on the wheelset clock, exactly as of the whole time column."""
        return median(lambda: (np.diff(c[TIME_COLUMN]) for _, c in self.blocks([TIME_COLUMN])))

    def value_range(self, column: str) -> tuple[float, float]:
        """Lowest and highest finite value of ``column`` (NaN, NaN when there is none)."""
        lo, hi = np.inf, -np.inf
        for _, c in self.blocks([column]):
            v = c[column][np.isfinite(c[column])]
            if v.size:
                lo, hi = min(lo, float(v.min())), max(hi, float(v.max()))
        return (lo, hi) if lo <= hi else (np.nan, np.nan)


def despike(posture: dict[str, np.ndarray], units: dict[str, str], p: SyncParams, *, counts: Counter | None = None,
            count_rows: tuple[int, int] | None = None) -> tuple[dict, dict[str, int]]:
    """Hampel-despike every angle and length signal; returns the cleaned signals and spike counts.

    A block read with a margin counts only the spikes in its rows ``count_rows`` (and adds
    them to ``counts``), so no spike is counted twice where blocks meet.
    """
    out, found = dict(posture), {}
    for name, values in posture.items():
        unit = units.get(name)
        if unit not in ("deg", "m"):
            continue
        floor = p.despike_min_deg if unit == "deg" else p.despike_min_m
        cleaned, spikes = hampel(values, half_window=p.despike_half_window, n_sigma=p.despike_n_sigma,
                                 min_deviation=floor)
        out[name] = cleaned
        if count_rows is not None:
            spikes = spikes[count_rows[0]: count_rows[1]]
        if spikes.any():
            found[name] = int(spikes.sum())
    if counts is not None:
        counts.update(found)
    return out, found


class Resampler:
    """One source, in the leeward frame (posture despiked), resampled onto grid blocks."""

    def __init__(self, src: Source, units: dict[str, str], *, leeward_side: str, params: SyncParams,
                 despiked: bool, columns: list[str] | None = None) -> None:
        self.src, self.units, self.leeward_side, self.params = src, units, leeward_side, params
        self.columns = columns or [c for c in src.reader.columns if c != TIME_COLUMN]
        self.limit = bridge_span_s(src.median_step, params.max_gap_samples)
        # a sample's spike test looks at medians up to two half-windows away
        self.margin = 2 * params.despike_half_window + 1 if despiked else 0
        self._spikes: Counter[str] = Counter()
        self._counted = 0  # rows whose spikes are counted

    @property
    def spikes(self) -> dict[str, int]:
        """Spikes removed so far per signal (leeward-frame names, in the source's column order)."""
        names = indices.leeward_frame({c: np.empty(0) for c in self.columns}, self.leeward_side)
        return {k: self._spikes[k] for k in names if self._spikes[k]}

    def onto(self, grid: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        i, j = self.src.rows_around(float(grid[0]), float(grid[-1]))
        lo, hi = max(0, i - self.margin), min(self.src.n, j + self.margin)
        raw = self.src.read([TIME_COLUMN, *self.columns], lo, hi)
        lee = indices.leeward_frame({k: raw[k] for k in self.columns}, self.leeward_side)
        if self.margin:
            cleaned, _ = despike(lee, self.units, self.params, counts=self._spikes,
                                 count_rows=(max(i, self._counted) - lo, j - lo))
            self._counted = max(self._counted, j)
            lee = cleaned
        cut = slice(i - lo, j - lo)
        return resample(raw[TIME_COLUMN][cut], {k: v[cut] for k, v in lee.items()}, grid, max_gap_s=self.limit)
