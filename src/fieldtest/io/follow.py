"""Following a posture log while the logger writes it: a growing file, a folder of rolling files, stdin.

Every follower only reads. Each :meth:`poll` returns the complete lines written since the
last one; a partial last line waits in a buffer until its newline arrives. A file that
shrinks was truncated (read again from its start); a path whose inode changes was rotated
(the old file is read to its end, then the new one from its start); in a folder, the files
are taken in name order, each read to its end before the next. The followers give lines as
bytes; :class:`LineParser` turns them into samples with the run.toml source section's dialect,
as ingest reads the finished file (the encoding, a byte-order mark, quoted cells, delimiter,
decimal comma, ``skip_rows``, comment lines, a units row that gives or checks the units, a
numeric or date-time time column, scale, offset), and
recognises a header line wherever it appears: each rolling file starts with one, and so does
a logger that restarts into the same file.
"""

from __future__ import annotations

import codecs
import csv
import datetime as dt
import os
import re
import select
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.errors import ConfigError, IngestError
from fieldtest.io.readers.base import EPOCH_MIN_S, TIME_UNITS, epoch
from fieldtest.io.readers.csv import INTEGER
from fieldtest.io.runconfig import SourceSpec
from fieldtest.io.units import resolve_unit, signal_conversion

HEADER_SEARCH_LINES = 50
_FINER_THAN_US = re.compile(r"([.,]\d{6})\d+")  # strptime's %f reads six digits at most
_ONE_BYTE_HINT = "Have the logger write UTF-8, or an 8-bit encoding such as cp1252 (encoding in [sources.posture])."


@dataclass
class Poll:
    lines: list[bytes]  # complete lines, as the file has them between newlines; the parser decodes them
    notes: list[str] = field(default_factory=list)  # "rotated", "truncated", "next file …"
    new_file: bool = False  # the lines start at a file's beginning (skip_rows applies)


def head_lines(path: Path, n: int = 200) -> list[bytes]:
    """The first ``n`` complete lines of ``path``: where its header is, for a follower that starts at the end."""
    with path.open("rb") as fh:
        return fh.read(1 << 16).split(b"\n")[:-1][:n]


class _Tail:
    """One file, read from a position; the partial last line is held back."""

    def __init__(self, path: Path, *, from_start: bool) -> None:
        self.path = path
        self.fh = path.open("rb")
        self.inode = os.fstat(self.fh.fileno()).st_ino
        if not from_start:
            self.fh.seek(0, os.SEEK_END)
        self.buffer = b""
        self.at_start = from_start or self.fh.tell() == 0

    def read(self) -> list[bytes]:
        data = self.fh.read()
        if not data:
            return []
        self.buffer += data
        *complete, self.buffer = self.buffer.split(b"\n")
        return complete

    def close(self) -> None:
        self.fh.close()


class FileFollower:
    """A growing file at ``path``; by default from its current end (``from_start`` reads it all)."""

    def __init__(self, path: Path, *, from_start: bool = False) -> None:
        if not path.exists():
            raise IngestError("does not exist", file=str(path),
                              hint="For a log the logger has yet to create, give the folder it writes into as SOURCE: "
                                   "the monitor takes each new file there")
        if not path.is_file():
            raise IngestError("is not a file the monitor can follow", file=str(path))
        self.path = path
        self.tail = _Tail(path, from_start=from_start)

    def head(self) -> list[bytes]:
        """The lines before the follower's position that hold the header (empty when it starts at the top)."""
        return [] if self.tail.at_start else head_lines(self.path)

    def poll(self) -> Poll:
        poll = Poll(self.tail.read(), new_file=self.tail.at_start)
        self.tail.at_start = False
        try:
            st = self.path.stat()
        except FileNotFoundError:
            return poll  # between the logger's rename and its new file
        if st.st_ino != self.tail.inode:
            poll.lines += self.tail.read()
            self.tail.close()
            self.tail = _Tail(self.path, from_start=True)
            poll.notes.append("rotated")
        elif st.st_size < self.tail.fh.tell():
            self.tail.fh.seek(0)
            self.tail.buffer = b""
            self.tail.at_start = True  # the file starts over: its metadata lines (skip_rows) come again
            poll.notes.append("truncated")
        return poll

    def close(self) -> None:
        self.tail.close()


class FolderFollower:
    """The rolling files a logger drops into ``folder`` (matching ``pattern``), in name order."""

    def __init__(self, folder: Path, pattern: str = "*", *, from_start: bool = False) -> None:
        self.folder, self.pattern = folder, pattern
        files = self.files()
        if not files:
            self.current = None
        else:
            first = files[0] if from_start else files[-1]
            self.current = _Tail(first, from_start=from_start)

    def files(self) -> list[Path]:
        """The folder's files that match the pattern, in name order."""
        return sorted(p for p in self.folder.glob(self.pattern) if p.is_file())

    def head(self) -> list[bytes]:
        return [] if self.current is None or self.current.at_start else head_lines(self.current.path)

    def poll(self) -> Poll:
        poll = Poll([])
        if self.current is None:
            files = self.files()
            if not files:
                return poll
            self.current = _Tail(files[0], from_start=True)
        poll.new_file = self.current.at_start
        self.current.at_start = False
        poll.lines += self.current.read()
        later = [p for p in self.files() if p.name > self.current.path.name]
        if later:  # the logger moved on: finish this file, then start the next
            poll.lines += self.current.read()
            if self.current.buffer:
                poll.lines.append(self.current.buffer)
            self.current.close()
            self.current = _Tail(later[0], from_start=True)
            poll.notes.append(f"next file {later[0].name}")
        return poll

    def close(self) -> None:
        if self.current is not None:
            self.current.close()


@dataclass
class Samples:
    """What one poll of a feed gives: samples in internal units, lines that were not samples, notes."""

    t: np.ndarray
    columns: dict[str, np.ndarray]
    bad_lines: int = 0
    notes: list[str] = field(default_factory=list)


class LogFeed:
    """A follower and its parser: the samples the logger wrote since the last poll."""

    def __init__(self, follower, parser: LineParser) -> None:
        self.follower, self.parser = follower, parser
        head = follower.head()
        if head:  # the follower starts at the end: the header is above it
            parser.feed(Poll(head, new_file=True))

    @property
    def start(self) -> dt.datetime | None:
        return self.parser.start

    def poll(self) -> Samples:
        poll = self.follower.poll()
        t, cols, bad = self.parser.feed(poll)
        return Samples(t, cols, bad, poll.notes)

    @property
    def done(self) -> bool:
        return getattr(self.follower, "closed", False)

    def close(self) -> None:
        self.follower.close()


class StdinFollower:
    """Lines on standard input, read without blocking."""

    def __init__(self) -> None:
        self.buffer = b""
        self.first = True
        self.closed = False

    def poll(self) -> Poll:
        fd = sys.stdin.fileno()
        data = b""
        while select.select([fd], [], [], 0)[0]:
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                self.closed = True
                break
            data += chunk
        self.buffer += data
        *complete, self.buffer = self.buffer.split(b"\n")
        poll = Poll(complete, new_file=self.first)
        self.first = self.first and not complete
        return poll

    def head(self) -> list[bytes]:
        return []

    def close(self) -> None:
        pass


class LineParser:
    """CSV lines of a posture log into ``(t, {signal: values})``, in internal units.

    The time column is a number (in ``time_unit``) or a date-time stamp (ISO 8601, or
    ``time_format``; naive stamps are in ``zone``), whose first value is the clock's zero.
    """

    def __init__(self, spec: SourceSpec, *, file: str, zone: dt.tzinfo = dt.UTC,
                 signals: tuple[str, ...] = ("roll", "lateral")) -> None:
        if spec.format != "csv":
            raise ConfigError(f"the monitor follows CSV and text logs; this source is {spec.format}", file=file,
                              hint="Set format = 'csv' in [sources.posture] for a text log.")
        if spec.time is None:
            raise ConfigError("the posture source has no 'time' column", file=file,
                              hint="Set time in [sources.posture].")
        missing = [s for s in signals if s not in spec.channels]
        if missing:
            raise ConfigError(f"the posture source maps no {', '.join(missing)}", file=file,
                              hint="Add them under [sources.posture.channels].")
        try:
            codec = codecs.lookup(spec.encoding)
        except LookupError as exc:
            raise ConfigError(f"encoding {spec.encoding!r} is not one Python knows", file=file,
                              hint="Check encoding in [sources.posture].") from exc
        if not "\n\n".encode(codec.name).endswith(b"\n\n"):  # UTF-16, UTF-32: a line end is not the byte split at
            raise ConfigError(f"the monitor follows logs whose line ends are single bytes; {codec.name} is not one",
                              file=file, hint=_ONE_BYTE_HINT)
        self.encoding = codec.name
        self.spec, self.file, self.signals = spec, file, signals
        self.columns: dict[str, int] | None = None
        self.time_index: int | None = None
        self.convert: dict[str, tuple[float, float]] = {}
        if not spec.units_row:  # run.toml alone gives the units: a problem with them is one of configuration
            for s in signals:
                try:
                    self._resolve(s, None)
                except IngestError as exc:
                    raise ConfigError(exc.message, **exc.fields) from exc
        self.start: dt.datetime | None = spec.start
        self.zone = zone
        self._scale = TIME_UNITS[spec.time_unit]
        self._epoch: dt.datetime | None = None
        self._unix: int | float | None = None  # the first numeric time, when it is a Unix time (else 0)
        self._skip = 0
        self._headless = 0  # lines read before any header was found
        self._units_pending = False

    def _header(self, cells: list[str]) -> bool:
        names = [c.strip() for c in cells]
        if self.spec.time.strip() not in names:
            return False
        index = {n: i for i, n in enumerate(names)}
        wanted = [self.spec.channels[s].column for s in self.signals]
        missing = [c for c in wanted if c.strip() not in index]
        if missing:
            raise IngestError(f"has a header without the column {missing[0]!r}", file=self.file,
                              hint="Check the column names in [sources.posture.channels].")
        self.time_index = index[self.spec.time.strip()]
        self.columns = {s: index[self.spec.channels[s].column.strip()] for s in self.signals}
        self._units_pending = self.spec.units_row
        return True

    def _resolve(self, signal: str, declared: str | None) -> None:
        """The conversion of ``signal`` into internal units, from run.toml's unit and the one the units row
        declares (``declared``), by the rules and with the messages of ingest."""
        ch = self.spec.channels[signal]
        try:
            unit, _ = resolve_unit(signal, ch.unit, declared, scaled=ch.scaled,
                                   key=f"[sources.posture.channels.{signal}]")
        except IngestError as exc:
            raise exc.within(file=self.file, signal=signal, column=ch.column) from exc
        factor, offset = signal_conversion(signal, unit)
        self.convert[signal] = (ch.scale * factor, ch.offset * factor + offset)

    def _units(self, cells: list[str]) -> None:
        """The units row: the unit of each channel run.toml gives none, and a check of those it gives."""
        for s, i in self.columns.items():
            self._resolve(s, cells[i] if i < len(cells) else None)

    def _time(self, cell: str) -> float | None:
        """Seconds on the logger's clock, from a number (``time_unit``) or a date-time stamp; None if neither.

        As ingest reads them: a number that is a Unix time (1980 or later in its unit) counts from
        the first, which is the start (integers exactly); ``%f`` takes a fraction of any length.
        """
        cell = cell.strip()
        try:
            value = int(cell) if INTEGER.match(cell) else float(cell.replace(",", ".") if self.spec.decimal == ","
                                                                  else cell)
        except ValueError:
            pass
        else:
            if self._unix is None:
                self._unix = value if value * self._scale >= EPOCH_MIN_S else 0
                if self._unix:
                    self.start = self.start or epoch(value, self.spec.time_unit, column=self.spec.time)
            return (value - self._unix) * self._scale
        try:
            stamp = (dt.datetime.strptime(_FINER_THAN_US.sub(r"\1", cell), self.spec.time_format)
                     if self.spec.time_format else dt.datetime.fromisoformat(cell))
        except ValueError:
            return None
        if stamp.tzinfo is None:
            stamp = stamp.replace(tzinfo=self.zone)
        if self._epoch is None:  # the first stamp is the clock's zero, and the log's start
            self._epoch = stamp
            self.start = self.start or stamp
        return (stamp - self._epoch).total_seconds()

    def feed(self, poll: Poll) -> tuple[np.ndarray, dict[str, np.ndarray], int]:
        """The samples in ``poll``'s lines, and how many lines could not be read as samples."""
        if poll.new_file:
            self._skip = self.spec.skip_rows
        times, rows, bad = [], [], 0
        sep, comma = self.spec.delimiter, self.spec.decimal == ","
        lines = poll.lines
        if lines and lines[0].startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
            raise IngestError("is UTF-16 text (it starts with UTF-16's byte-order mark), which the monitor cannot "
                              "follow line by line", file=self.file, hint=_ONE_BYTE_HINT)
        if lines and lines[0].startswith(codecs.BOM_UTF8):  # only a file's first line, which starts a poll, has one
            lines = [lines[0].removeprefix(codecs.BOM_UTF8), *lines[1:]]
        enc = self.encoding
        for raw in lines:
            if self._skip:
                self._skip -= 1
                continue
            line = raw.decode(enc, errors="replace").rstrip("\r")
            if not line.strip() or (self.spec.comment and line.lstrip().startswith(self.spec.comment)):
                continue
            cells = next(csv.reader([line], delimiter=sep)) if '"' in line else line.split(sep)
            t = self._time(cells[self.time_index]) if self.columns is not None and self.time_index < len(cells) \
                else None
            if t is None:
                if self._header(cells):
                    continue
                if self._units_pending:
                    self._units_pending = False
                    self._units(cells)
                    continue
                bad += 1
                self._headless += self.columns is None
                if self._headless >= HEADER_SEARCH_LINES:
                    raise IngestError(f"has no header line with the time column {self.spec.time!r} in its first "
                                      f"{HEADER_SEARCH_LINES} lines (one of them: {line[:80]!r})", file=self.file,
                                      hint="Check time, delimiter and skip_rows in [sources.posture].")
                continue
            try:
                values = [cells[i] for i in self.columns.values()]
                rows.append([float(v.replace(",", ".") if comma else v) for v in values])
                times.append(t)
            except (ValueError, IndexError):
                bad += 1  # a damaged line: the logger's, not ours to fix
        if not rows:
            return np.empty(0), {s: np.empty(0) for s in self.signals}, bad
        if len(self.convert) < len(self.signals):
            raise IngestError("has samples before the units row that gives their units", file=self.file,
                              hint="Set unit for each channel in [sources.posture.channels].")
        a = np.asarray(rows)
        cols = {s: a[:, k] * self.convert[s][0] + self.convert[s][1] for k, s in enumerate(self.signals)}
        return np.asarray(times), cols, bad
