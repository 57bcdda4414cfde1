"""ASAM MDF4 (vehicle loggers): channels by name across channel groups, each group with its own master time.

Every group's master channel counts seconds from the measurement start in the header, so
channels of other groups (GPS or speed at 10 Hz beside forces at 260 Hz) are put on the
time base of the first requested channel, never extrapolated past their own span.

A logger that lost power leaves its file unfinalized. asammdf then reads a copy, which it
finalizes, in its temporary folder: the reader's ``scratch`` folder, which the caller removes
once the file is read, so a copy is never left behind (asammdf keeps it when the read fails).
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.quiet import quiet
from fieldtest.io.readers.base import RawSource, Wanted, first_line, missing_column, onto, rate_of
from fieldtest.io.runconfig import SourceSpec


@contextlib.contextmanager
def opened(path: Path, scratch: Path | None = None) -> Iterator:
    """The MDF4 file at ``path``, open (an unfinalized file's finalized copy made in ``scratch``), closed after.

    asammdf's log lines and warnings are kept off stderr meanwhile. Without ``scratch``, the copy
    goes to a temporary folder of the system's, removed after the block even when the read fails.

    Raises
    ------
    IngestError
        The file is no MDF4 file asammdf can read.
    """
    from asammdf import MDF

    # the folder outlives quiet(), which frees a half-made MDF, and with it its open file there, on an error
    with (tempfile.TemporaryDirectory(prefix="fieldtest-mdf4-", ignore_cleanup_errors=True) if scratch is None
          else contextlib.nullcontext(scratch)) as folder, quiet("asammdf"):
        try:
            mdf = MDF(path, temporary_folder=str(folder))
        except Exception as exc:  # asammdf raises bare Exception subclasses on corruption
            raise IngestError(f"is not a readable MDF4 file: {first_line(exc)}") from exc
        try:
            yield mdf
        finally:
            mdf.close()


def read(path: Path, spec: SourceSpec, wanted: list[Wanted], scratch: Path | None) -> RawSource:
    """Read ``wanted`` channels of an MDF4 file onto the time base of the first."""
    with opened(path, scratch) as mdf:
        columns, units, dtypes, resampled = {}, {}, {}, {}
        time = None
        for item in wanted:
            group, index = _locate(mdf, item, default_group=spec.group)
            signal = mdf.get(item.column, group=group, index=index)
            t = np.asarray(signal.timestamps, dtype=np.float64)
            values = np.asarray(signal.samples)
            if values.dtype.kind not in "iuf":
                raise IngestError(f"holds {values.dtype} values, not numbers", column=item.column)
            values = values.astype(np.float64)
            if time is None:
                time = t
            elif t.shape != time.shape or not np.array_equal(t, time):
                resampled[item.column] = {"group": _group_label(mdf, group), "rate_hz": rate_of(t),
                                          "samples": int(values.size)}
                values = onto(time, t, values)
            columns[item.column] = values
            units[item.column] = str(signal.unit or "")
            dtypes[item.column] = str(signal.samples.dtype)
        start = mdf.header.start_time
    return RawSource(time=time, columns=columns, start=start, units=units, dtypes=dtypes, resampled=resampled)


def _group_label(mdf, group: int) -> str:
    cg = mdf.groups[group].channel_group
    name = getattr(cg, "acq_name", "") or getattr(cg, "comment", "") or ""
    return f"{group} {name!r}" if name else str(group)


def _matches(mdf, group: int, wanted: str) -> bool:
    cg = mdf.groups[group].channel_group
    source = getattr(cg, "acq_source", None)
    names = {str(group), getattr(cg, "acq_name", "") or "", getattr(cg, "comment", "") or "",
             getattr(source, "name", "") or "" if source is not None else ""}
    return wanted in names - {""}


def _locate(mdf, item: Wanted, *, default_group: str | None) -> tuple[int, int]:
    """The (group, index) of a channel; a name in several groups needs its ``group``."""
    if item.column not in mdf.channels_db:
        raise missing_column(item.column, sorted(mdf.channels_db), "channel")
    places = list(mdf.whereis(item.column))
    wanted_group = item.group or default_group
    if wanted_group is not None:
        chosen = [p for p in places if _matches(mdf, p[0], wanted_group)]
        if not chosen:
            found = ", ".join(_group_label(mdf, g) for g, _ in places)
            raise IngestError(f"is not in a channel group named {wanted_group!r}; it is in group(s) {found}",
                              column=item.column, hint="Set 'group' to a group's index or acquisition name.")
        places = chosen
    if len(places) > 1:
        found = ", ".join(_group_label(mdf, g) for g, _ in places)
        raise IngestError(f"is found in {len(places)} channel groups ({found})", column=item.column,
                          hint=f"Set group in [sources.<source>.channels.<signal>] (column {item.column!r}) "
                               "to the group's index or acquisition name.")
    try:
        return places[0]
    except IndexError as exc:  # channels_db and whereis disagree: a damaged file
        raise IngestError(f"lists channel {item.column!r} but it cannot be found: {first_line(exc)}",
                          column=item.column) from exc
