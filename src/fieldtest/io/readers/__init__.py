"""Readers for the raw formats a run.toml may name: one module per format behind one protocol.

Binary formats (``parquet``, ``tdms``, ``mdf4``) are read whole by their libraries through
:func:`read_source`; CSV and text exports have their layout read by
:mod:`fieldtest.io.readers.csv` and are parsed by :mod:`fieldtest.io.readers.csv_parse`
(streamed into Parquet, so memory stays bounded on long logs). Every failure is an
:class:`~fieldtest.errors.IngestError` that names the file and, where it applies, the
column, the value and the run.toml key that would fix it.
"""

from __future__ import annotations

from pathlib import Path

from fieldtest.errors import IngestError
from fieldtest.io.readers import mdf4, parquet, tdms
from fieldtest.io.readers.base import RawSource, Reader, Wanted, check_file, first_line
from fieldtest.io.runconfig import SourceSpec

#: The binary readers by run.toml ``format``. CSV is streamed, not read whole.
READERS: dict[str, Reader] = {"parquet": parquet.read, "tdms": tdms.read, "mdf4": mdf4.read}

__all__ = ["READERS", "RawSource", "Wanted", "check_file", "read_source"]


def read_source(path: Path, spec: SourceSpec, wanted: list[Wanted], *, source: str,
                scratch: Path | None = None) -> RawSource:
    """Read the ``wanted`` columns of a binary source (parquet, tdms, mdf4) at ``path``.

    ``scratch``: an empty folder for the reader's own files, which the caller removes (by
    default the reader that needs one makes a temporary folder of the system's).

    Raises
    ------
    IngestError
        Missing or unreadable file, missing column (with a 'did you mean'), a format-specific
        corruption, or anything in the file the reader does not handle: never a bare
        library exception.
    """
    if spec.format not in READERS:
        raise ValueError(f"read_source reads {sorted(READERS)}; {spec.format} is parsed by "
                         "fieldtest.io.readers.csv_parse")
    check_file(path, source=source)
    where = {"file": str(path), "source": source}
    try:
        raw = READERS[spec.format](path, spec, wanted, scratch)
    except IngestError as exc:
        raise exc.within(**where) from exc
    except Exception as exc:  # a library meets content no reader foresaw: still a message, never a crash
        raise IngestError(f"cannot be read as {spec.format}: {type(exc).__name__}: {first_line(exc)}", **where,
                          hint="Check 'format', 'group' and the channel names in run.toml; --verbose shows "
                               "where the reader stopped.") from exc
    for column, values in raw.columns.items():
        if values.shape != raw.time.shape:
            raise IngestError(f"has {values.size} samples but the time base has {raw.time.size}", **where,
                              column=column, hint="Channels of another rate need their own 'group'.")
    return raw
