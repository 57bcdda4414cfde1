"""What every reader shares: the protocol, the result type, and the checks and messages they all use.

A reader turns one raw file into a :class:`RawSource`: a time base in seconds, the requested
columns exactly as logged (before any unit conversion, which happens once, in the ingest
stage), the units the file declares for them, and the start stamp the file carries, with its
zone when it has one. A tenth format is a new module with one ``read`` function that fills
this protocol, registered in :data:`fieldtest.io.readers.READERS`.
"""

from __future__ import annotations

import datetime as dt
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple, Protocol, TypeVar

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.runconfig import SourceSpec, data_files
from fieldtest.io.suggest import did_you_mean

#: A numeric time at or beyond 1980-01-01 (in seconds, after ``time_unit``) is an epoch, not a run clock.
EPOCH_MIN_S = 315_532_800.0

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


class Wanted(NamedTuple):
    """One column a run.toml asks for, and the channel group it lies in (tdms, mdf4)."""

    column: str
    group: str | None = None


@dataclass
class RawSource:
    """A source file's time base and requested columns, as logged.

    ``time`` is in seconds on the source's clock: as logged for a relative time column, or
    from the first sample for an absolute one (whose stamp is then ``start``). ``start`` is
    aware when the file says which zone it is in, naive when it does not (run.toml's
    ``timezone`` then applies).
    """

    time: np.ndarray
    columns: dict[str, np.ndarray]
    start: dt.datetime | None = None
    units: dict[str, str] = field(default_factory=dict)
    dtypes: dict[str, str] = field(default_factory=dict)
    resampled: dict[str, dict] = field(default_factory=dict)


class Reader(Protocol):
    """Read the ``wanted`` columns of ``path``; the first one sets the time base when ``spec.time`` is unset.

    ``scratch`` is an empty folder for any file the reader's library must make on the way
    (asammdf's finalized copy of an unfinalized MDF4), which the caller removes; ``None``: a
    reader that needs one makes a temporary folder of its own.
    """

    def __call__(self, path: Path, spec: SourceSpec, wanted: list[Wanted], scratch: Path | None) -> RawSource: ...


T = TypeVar("T")


def interruptibly(call: Callable[[], T]) -> T:
    """``call()`` on a helper thread, while the calling thread waits for it a tenth of a second at a time.

    For a library call that holds on to the thread until a whole file is read (polars'
    streaming CSV sink, pyarrow's Parquet read): neither returns to Python before it is done,
    nor can be cancelled, and Python runs a signal's handler only on the main thread, between
    two bytecodes. Called directly, a Ctrl-C or SIGTERM would wait for the whole file (a
    minute or more for a day's CSV). The wait is a ``join`` of a tenth of a second at a time,
    because the kernel may hand the signal to any thread, and only a wait that ends lets the
    main thread run its handler. So the stack unwinds within a tenth of a second, temporary
    files go, and the command exits; the helper is a daemon thread, so the exit does not wait
    for the library. What ``call`` raises is raised here.
    """
    result: list[T] = []
    failed: list[BaseException] = []

    def work() -> None:
        try:
            result.append(call())
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
            failed.append(exc)

    helper = threading.Thread(target=work, name="fieldtest-read", daemon=True)
    helper.start()
    while helper.is_alive():
        helper.join(0.1)
    if failed:
        raise failed[0]
    return result[0]


def check_file(path: Path, *, source: str) -> None:
    """The source file exists and is not empty."""
    if not path.is_file():
        near = did_you_mean(path.name, [p.name for p in data_files(path.parent)]) if path.parent.is_dir() else ""
        hint = "Check 'file' in run.toml." + (f" {near}" if near.startswith("Did you mean") else "")
        raise IngestError("file not found", file=str(path), source=source, hint=hint)
    if path.stat().st_size == 0:
        raise IngestError("file is empty (0 bytes)", file=str(path), source=source)


def missing_column(column: str, available: list[str], what: str = "column") -> IngestError:
    """The error for a column run.toml names that the file does not have, with the closest names."""
    return IngestError(f"has no {what} {column!r}. {did_you_mean(column, available)}", column=column)


def first_line(exc: BaseException) -> str:
    """The first line of an exception's text (library messages can run to pages)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def seconds_from_stamps(stamps: np.ndarray, *, column: str) -> tuple[np.ndarray, dt.datetime]:
    """Absolute stamps (``datetime64``) as seconds from the first, and the first as a naive datetime."""
    stamps = np.asarray(stamps).astype("datetime64[ns]")
    if stamps.size == 0:
        raise IngestError("time column holds no samples", column=column)
    nat = np.isnat(stamps)
    if nat.any():
        row = int(np.flatnonzero(nat)[0])
        raise IngestError(f"time has no value (NaT) at data row {row + 1}", column=column, row=row + 1)
    ns = stamps.astype(np.int64)
    start = dt.datetime(1970, 1, 1) + dt.timedelta(microseconds=int(ns[0]) / 1000)
    return (ns - ns[0]) * 1e-9, start


def numeric_time(values: np.ndarray, *, unit: str, column: str) -> tuple[np.ndarray, dt.datetime | None]:
    """A numeric time column in ``unit`` as seconds; an epoch (from 1980 on) becomes seconds from its first sample.

    An epoch's start is returned as an aware UTC datetime (Unix time is UTC by definition).
    Integer columns are shifted before they are scaled, so nanosecond epochs stay exact.

    Raises
    ------
    IngestError
        When a float32 column cannot resolve its own sample step (a tenth of it) at its end.
    """
    values = np.asarray(values)
    factor = TIME_UNITS[unit]
    if values.size == 0:
        raise IngestError("time column holds no samples", column=column)
    if values.dtype == np.float32 and values.size > 1:
        step = float(np.median(np.diff(values[: min(values.size, 10_000)].astype(np.float64)))) * factor
        biggest = float(np.nanmax(np.abs(values)))
        resolution = float(np.spacing(np.float32(biggest))) * factor
        if step > 0 and resolution > step / 10:
            raise IngestError(
                f"time is stored as float32, whose resolution at {biggest * factor:.6g} s is {resolution:.3g} s, "
                f"more than a tenth of the sample step {step:.3g} s: the sample times cannot be told apart",
                column=column, hint="Export the time column as float64, or as integer counts with time_unit.")
    first = values[0]
    if np.issubdtype(values.dtype, np.integer):
        if float(first) * factor >= EPOCH_MIN_S:
            start = epoch(int(first), unit, column=column)
            return (values.astype(np.int64) - int(first)).astype(np.float64) * factor, start
        return values.astype(np.float64) * factor, None
    time = values.astype(np.float64) * factor if factor != 1.0 or values.dtype != np.float64 else values
    if np.isfinite(first) and float(first) * factor >= EPOCH_MIN_S:
        return time - time[0], epoch(float(first), unit, column=column)
    return time, None


def epoch(value: float | int, unit: str, *, column: str | None = None) -> dt.datetime:
    """A Unix time ``value`` in ``unit`` as an aware UTC datetime (integers exactly).

    Raises
    ------
    IngestError
        When the value is not finite, or lies beyond the year 9999 (a time column in another unit).
    """
    per_s = {"s": 1, "ms": 10**3, "us": 10**6, "ns": 10**9}[unit]
    if not np.isfinite(value):
        raise IngestError(f"time is not a finite number at data row 1 (value {float(value)})", column=column, row=1)
    whole, rest = divmod(value, per_s)
    try:
        return dt.datetime(1970, 1, 1, tzinfo=dt.UTC) + dt.timedelta(seconds=int(whole),
                                                                     microseconds=rest * 1e6 / per_s)
    except OverflowError:
        raise IngestError(f"time starts at {float(value):g} {unit}, past the year 9999 as a Unix time",
                          column=column, hint="Check time_unit.") from None


def onto(time: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` sampled at ``t`` interpolated onto ``time``, NaN outside ``t``'s span (never extrapolated)."""
    out = np.interp(time, t, np.asarray(values, dtype=np.float64))
    out[(time < t[0]) | (time > t[-1])] = np.nan
    return out


def rate_of(t: np.ndarray) -> float:
    """The median sample rate of a time base, in Hz."""
    steps = np.diff(t[: min(t.size, 100_000)])
    return float(1.0 / np.median(steps)) if steps.size and np.median(steps) > 0 else float("nan")
