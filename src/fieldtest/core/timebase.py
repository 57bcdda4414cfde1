"""Checks of a logged time column: monotonic, gaps, measured sample rate."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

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
        The measured rate is the inverse of the median step, robust to gaps.

    Raises
    ------
    IngestError
        With ``column='time'`` and the row when the column has fewer than two samples,
        holds NaN or infinity, or does not strictly increase.
    """
    t = np.asarray(time_s, dtype=float)
    if t.size < 2:
        raise IngestError(f"time column has {t.size} sample(s); at least 2 are needed")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise IngestError(f"time is not a finite number at data row {bad[0] + 1} (value {float(t[bad[0]])})", row=int(bad[0]) + 1)
    dt = np.diff(t)
    back = np.flatnonzero(dt <= 0)
    if back.size:
        i = int(back[0])
        what = "repeats" if dt[i] == 0 else "goes backwards"
        hint = ("The clock seems to have reset: split the log into two runs at this row." if t[i + 1] < 0.5 * t[i]
                else "Duplicate or reordered rows: check the DAQ export.")
        raise IngestError(
            f"time is not monotonic: it {what} at data row {i + 2} ({float(t[i])!r} then {float(t[i + 1])!r})",
            row=i + 2,
            value=float(t[i + 1]),
            hint=hint,
        )
    step = float(np.median(dt, overwrite_input=True))  # sorts dt in place: no copy of a long column
    dt = np.diff(t)
    gap_idx = np.flatnonzero(dt > gap_factor * step)
    gaps = [Gap(float(t[i]), float(t[i + 1]), int(round(dt[i] / step)) - 1) for i in gap_idx]
    rate = 1.0 / step
    return Timebase(
        n_samples=int(t.size),
        start_s=float(t[0]),
        end_s=float(t[-1]),
        rate_hz=rate,
        nominal_rate_hz=nominal_rate_hz,
        rate_deviation=rate / nominal_rate_hz - 1.0,
        gaps=gaps,
    )
