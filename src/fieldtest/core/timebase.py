"""Checks of a logged time column: monotonic, gaps, measured sample rate."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

import numpy as np

from fieldtest.core.blocks import median
from fieldtest.errors import IngestError

NOMINAL_RATE_HZ = 260.0


@dataclass(frozen=True)
class Gap:
    """Missing rows in a log: the last time before and the first after, in source seconds."""

    start_s: float
    end_s: float
    missing_samples: int


@dataclass(frozen=True)
class Timebase:
    """What the time column says about a log."""

    n_samples: int
    start_s: float
    end_s: float
    rate_hz: float
    nominal_rate_hz: float
    rate_deviation: float
    gaps: list[Gap] = field(default_factory=list)

    @property
    def missing_samples(self) -> int:
        return sum(g.missing_samples for g in self.gaps)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["missing_samples"] = self.missing_samples
        return out


def check_time(time_s: np.ndarray, *, nominal_rate_hz: float = NOMINAL_RATE_HZ, gap_factor: float = 1.5) -> Timebase:
    """Validate a time column and measure its sample rate and gaps.

    Parameters
    ----------
    time_s
        Sample times in seconds on the source's own clock.
    nominal_rate_hz
        Rate the acquisition system was set to.
    gap_factor
        A step longer than ``gap_factor`` times the median step is a gap.

    Returns
    -------
    Timebase
        Gaps are steps longer than ``gap_factor`` times the median step. The measured rate
        is the inverse of the mean step outside the gaps: robust to gaps, and to stamps
        rounded to a coarse resolution, which the median step is not (a 30 fps camera
        stamped in whole milliseconds steps 33 ms twice and 34 ms once: the median says
        30.3 Hz, the mean 30.0 Hz).

    Raises
    ------
    IngestError
        With ``column='time'`` and the row when the column has fewer than two samples,
        holds NaN or infinity, or does not strictly increase.
    """
    t = np.asarray(time_s, dtype=float)
    return check_time_blocks(lambda: iter([(0, t)]), n=t.size, nominal_rate_hz=nominal_rate_hz, gap_factor=gap_factor)


def check_time_blocks(blocks: Callable[[], Iterable[tuple[int, np.ndarray]]], *, n: int,
                      nominal_rate_hz: float = NOMINAL_RATE_HZ, gap_factor: float = 1.5) -> Timebase:
    """:func:`check_time` of a time column of ``n`` rows given as blocks.

    ``blocks()`` gives ``(first row, times)`` of consecutive blocks, each with the next
    block's first row as well (so no step is lost at a seam), and is called once per pass.
    """
    if n < 2:
        raise IngestError(f"time column has {n} sample(s); at least 2 are needed")
    for start, t in blocks():
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            row = start + int(bad[0])
            raise IngestError(f"time is not a finite number at data row {row + 1} (value {float(t[bad[0]])})",
                              row=row + 1)
    first = last = None
    for start, t in blocks():
        dt = np.diff(t)
        back = np.flatnonzero(dt <= 0)
        if back.size:
            i = int(back[0])
            what = "repeats" if dt[i] == 0 else "goes backwards"
            hint = ("The clock seems to have reset: split the log into two runs at this row." if t[i + 1] < 0.5 * t[i]
                    else "Duplicate or reordered rows: check the DAQ export.")
            raise IngestError(
                f"time is not monotonic: it {what} at data row {start + i + 2} ({float(t[i])!r} then "
                f"{float(t[i + 1])!r})",
                row=start + i + 2,
                value=float(t[i + 1]),
                hint=hint,
            )
        first = float(t[0]) if first is None else first
        last = float(t[-1])
    step = median(lambda: (np.diff(t) for _, t in blocks()))
    gaps = []
    for _, t in blocks():
        dt = np.diff(t)
        gaps += [Gap(float(t[i]), float(t[i + 1]), int(round(dt[i] / step)) - 1)
                 for i in np.flatnonzero(dt > gap_factor * step)]
    inside = n - 1 - len(gaps)  # at least one: a step of the median's length is not a gap
    rate = inside / (last - first - sum(g.end_s - g.start_s for g in gaps))
    return Timebase(
        n_samples=int(n),
        start_s=first,
        end_s=last,
        rate_hz=rate,
        nominal_rate_hz=nominal_rate_hz,
        rate_deviation=rate / nominal_rate_hz - 1.0,
        gaps=gaps,
    )
