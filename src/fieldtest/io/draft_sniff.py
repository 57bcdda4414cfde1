"""Sniff one raw file for what run.toml needs to read it, per format (``fieldtest init``)."""

from __future__ import annotations

import codecs
import datetime as dt
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.core.timebase import check_time
from fieldtest.errors import IngestError
from fieldtest.io.draft_names import TIME_NAMES, TIME_UNITS, UNITS, en14363_names, match_signal, split_name
from fieldtest.io.readers.base import EPOCH_MIN_S
from fieldtest.io.readers.base import TIME_UNITS as SECONDS_PER
from fieldtest.io.readers.csv import DELIMITERS, NUMBER

TEXT_SUFFIXES = (".csv", ".txt", ".tsv", ".dat", ".asc")
BINARY_FORMATS = {".parquet": "parquet", ".pq": "parquet", ".tdms": "tdms", ".mf4": "mdf4", ".mdf": "mdf4"}
_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(:\d{2}([.,]\d+)?)?(Z|[+-]\d{2}:?\d{2})?$")
_DMY = re.compile(r"^\d{2}\.\d{2}\.\d{4} \d{2}:\d{2}:\d{2}([.,]\d+)?$")
#: A start stamp in a metadata line above the header ("Start time<TAB>04.03.2026 10:15:00.000",
#: "Start;2016-05-12 14:03:11"), or a date line and a time line ("Datum: 12.05.2016", "Zeit: 14:03:11").
_START_WORDS = re.compile(r"start|begin|trigger|record|aufnahme|messung", re.I)
_STAMP_WORDS = re.compile(r"date|datum|time|zeit", re.I)
_DATE = r"(?P<date>\d{4}-\d{2}-\d{2}|\d{4}/\d{2}/\d{2}|\d{2}\.\d{2}\.\d{4})"
_CLOCK = r"(?P<clock>\d{2}:\d{2}:\d{2}(?:[.,]\d+)?)(?P<zone>Z|[+-]\d{2}:?\d{2}| ?UTC| ?GMT)?"
_ALONE = r"(?<![\w.:/-]){}(?!\w|:|[.,/-]\w)"  # not part of a name or a number ("R01_2016-05-12.bin")
_STAMP_IN_LINE = re.compile(_ALONE.format(rf"{_DATE}(?:[T ]+{_CLOCK})?"))
_CLOCK_IN_LINE = re.compile(_ALONE.format(_CLOCK))


@dataclass
class Guess:
    """One mapped channel: the signal, its column (and group), its unit and how sure the guess is."""

    signal: str
    column: str
    unit: str | None
    sure: bool
    group: str | None = None
    declared: bool = False  # the unit comes from the file (a units row, unit_string, an MDF4 unit)
    note: str | None = None  # why the guess needs checking, beyond its name
    rate_hz: float | None = None  # its own rate, in a binary file whose groups run at their own rates


@dataclass
class SourceDraft:
    """What run.toml needs to read one file."""

    file: str
    format: str
    keys: dict[str, object] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)  # key → CHECK comment
    channels: list[Guess] = field(default_factory=list)
    rate_hz: float | None = None
    unmapped: list[str] = field(default_factory=list)
    start: tuple[dt.datetime, str] | None = None  # a start stamp the file's metadata lines give, and those lines
    first_time_s: float = 0.0  # the first row's time on the source's clock

    def signals(self) -> set[str]:
        return {g.signal for g in self.channels}


def _decode_head(path: Path) -> tuple[str, str | None, str]:
    """(text of the head, encoding key for run.toml or None for UTF-8, a note)."""
    head = path.read_bytes()[:65536]
    if head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        return head.decode("utf-16", errors="replace"), None, ""
    try:
        return head.decode("utf-8"), None, ""
    except UnicodeDecodeError as exc:
        if exc.start > len(head) - 4:  # cut inside a character at the end of the head
            return head[: exc.start].decode("utf-8"), None, ""
        return head.decode("cp1252", errors="replace"), "cp1252", "not UTF-8: cp1252 (Windows) guessed; latin-1 is the other usual one"


def _cells(line: str, delimiter: str) -> list[str]:
    return [c.strip().strip('"') for c in line.split(delimiter)]


def _numeric(cell: str) -> bool:
    return bool(NUMBER.match(cell) or _ISO.match(cell) or _DMY.match(cell))


def _layout(lines: list[str]) -> tuple[str, int, bool] | None:
    """(delimiter, header line index, units row) of the first line followed by numeric rows."""
    best = None
    for delimiter in DELIMITERS:
        for i, line in enumerate(lines[:60]):
            names = _cells(line, delimiter)
            if len(names) < 2 or any(NUMBER.match(n) for n in names if n):
                continue
            rows = [r for r in lines[i + 1: i + 8] if r.strip() and not r.startswith("#")]
            if len(rows) < 2:
                continue
            units_row = not all(_numeric(c) for c in _cells(rows[0], delimiter) if c)
            data = rows[1:] if units_row else rows
            if data and all(len(_cells(r, delimiter)) == len(names) and all(_numeric(c) for c in _cells(r, delimiter))
                            for r in data[:4]):
                if best is None or (i, -len(names)) < (best[1], -best[3]):
                    best = (delimiter, i, units_row, len(names))
                break
    return None if best is None else best[:3]


def draft_text(path: Path, run_dir: Path) -> SourceDraft:
    """Sniff a CSV or text export."""
    text, encoding, enc_note = _decode_head(path)
    lines = text.lstrip("\ufeff").splitlines()
    found = _layout(lines)
    out = SourceDraft(file=path.relative_to(run_dir).as_posix(), format="csv")
    if found is None:
        raise IngestError("has no header line followed by rows of numbers in its first 60 lines", file=str(path),
                          hint="Write the source section of run.toml by hand (docs/run-toml.md).")
    delimiter, header_at, units_row = found
    names = _cells(lines[header_at], delimiter)
    rows = [r for r in lines[header_at + 1:] if r.strip() and not r.startswith("#")]
    units = _cells(rows[0], delimiter) if units_row else [""] * len(names)
    data = [_cells(r, delimiter) for r in rows[1 if units_row else 0:][:2000] if len(_cells(r, delimiter)) == len(names)]
    decimal = "," if delimiter != "," and any(re.search(r"\d,\d", c) for row in data[:20] for c in row) else "."
    if delimiter != ",":
        out.keys["delimiter"] = delimiter
    if decimal == ",":
        out.keys["decimal"] = ","
    if header_at:
        out.keys["skip_rows"] = header_at
    if units_row:
        out.keys["units_row"] = True
    if encoding:
        out.keys["encoding"] = encoding
        out.notes["encoding"] = enc_note
    if names[0].startswith("#"):
        out.keys["comment"] = ""
    # the time column: by name, else the first column
    time_i = next((i for i, n in enumerate(names) if TIME_NAMES.match(split_name(n)[0].replace(" ", "_"))), 0)
    out.keys["time"] = names[time_i]
    if not TIME_NAMES.match(split_name(names[time_i])[0]):
        out.notes["time"] = "the first column was taken as time"
    first = data[0][time_i] if data else ""
    cells = [r[time_i] for r in data]
    if _DMY.match(first):
        out.keys["time_format"] = "%d.%m.%Y %H:%M:%S" + (",%f" if "," in first else ".%f" if "." in first else "")
        out.rate_hz = _measured_rate(_stamp_seconds(cells, out.keys["time_format"]))
    elif _ISO.match(first):
        out.rate_hz = _measured_rate(_stamp_seconds(cells, None))
    else:
        declared = TIME_UNITS.get((units[time_i] or "").strip("[]() ").lower()) or TIME_UNITS.get(
            (split_name(names[time_i])[1] or "").lower())
        values = [float(r[time_i].replace(",", ".")) for r in data if NUMBER.match(r[time_i])]
        unit = declared or _time_unit_from_steps(values)
        if unit != "s":
            out.keys["time_unit"] = unit
            if not declared:
                out.notes["time_unit"] = f"from the sample step: {unit} gives a plausible rate"
        seconds = [v * SECONDS_PER[unit] for v in values]
        out.rate_hz = _measured_rate(seconds)
        if seconds and seconds[0] < EPOCH_MIN_S:  # Unix times carry their start; a `start` would override it
            out.start = _metadata_start(lines[:header_at])
            out.first_time_s = seconds[0]
    declared = dict(zip(names, units, strict=False)) if units_row else {}  # a short units row: no unit
    _map_names(out, [n for i, n in enumerate(names) if i != time_i and n], declared)
    return out


def _time_unit_from_steps(values: list[float]) -> str:
    """The time unit in which the median step gives a rate between 1 Hz and 100 kHz (seconds first)."""
    if len(values) < 2:
        return "s"
    step = float(np.median(np.diff(values)))
    for unit, factor in SECONDS_PER.items():
        if step > 0 and 1.0 <= 1.0 / (step * factor) <= 1e5:
            return unit
    return "s"


def _measured_rate(seconds: list[float]) -> float | None:
    """The rate ingest will measure (:func:`~fieldtest.core.timebase.check_time`) from the first rows' times,
    or None when there are too few or they do not increase."""
    try:
        return check_time(np.asarray(seconds, dtype=float)).rate_hz
    except IngestError:
        return None


def _stamp_seconds(cells: list[str], time_format: str | None) -> list[float]:
    """Date-time cells in ``time_format`` (None: ISO 8601) as seconds from the first; none when one is in
    another layout."""
    try:
        stamps = [dt.datetime.fromisoformat(c) if time_format is None else dt.datetime.strptime(c, time_format)
                  for c in cells]
        return [(s - stamps[0]).total_seconds() for s in stamps]
    except (ValueError, TypeError):  # a cell in another layout; naive and zoned stamps mixed
        return []


def _metadata_start(lines: list[str]) -> tuple[dt.datetime, str] | None:
    """A start stamp in the metadata lines above the header, and the line(s) it was read from.

    A line that names a start and holds a date with its clock time, else one that names a date
    or a time (an export date is not taken over a start); else a date line and a clock-time
    line. Day-first dates (``12.05.2016``) and year-first ones (``2016-05-12``,
    ``2016/05/12``); a date with slashes and the year last is ambiguous (day or month first)
    and is not read.
    """
    starts = [line for line in lines if _START_WORDS.search(line)]
    named = starts + [line for line in lines if _STAMP_WORDS.search(line) and line not in starts]
    date_line = clock_line = None
    for line in named:
        m = _STAMP_IN_LINE.search(line)
        if m and m["clock"]:
            return _stamp(m["date"], m["clock"], m["zone"]), line.strip()
        if m and date_line is None:
            date_line, date = line, m["date"]
        elif (c := _CLOCK_IN_LINE.search(line)) and clock_line is None:
            clock_line, clock, zone = line, c["clock"], c["zone"]
    if date_line is None or clock_line is None:
        return None
    return _stamp(date, clock, zone), f"{date_line.strip()} / {clock_line.strip()}"


def _stamp(date: str, clock: str, zone: str | None) -> dt.datetime:
    day = (dt.datetime.strptime(date, "%d.%m.%Y") if "." in date
           else dt.datetime.strptime(date.replace("/", "-"), "%Y-%m-%d"))
    zone = "+00:00" if zone and zone.strip() in ("UTC", "GMT") else zone  # fromisoformat: any fraction, either mark
    return dt.datetime.fromisoformat(f"{day:%Y-%m-%d}T{clock}{zone or ''}")


# --- binary formats -----------------------------------------------------------------------


def draft_parquet(path: Path, run_dir: Path) -> SourceDraft:
    """Sniff a Parquet file: its time column (a timestamp, or a name like time_s) and channels."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = pq.read_schema(path)
    out = SourceDraft(file=path.relative_to(run_dir).as_posix(), format="parquet")
    stamps = [f.name for f in schema if pa.types.is_timestamp(f.type)]
    by_name = [n for n in schema.names if TIME_NAMES.match(split_name(n)[0])]
    time = (stamps or by_name or [schema.names[0]])[0]
    out.keys["time"] = time
    if not stamps and not by_name:
        out.notes["time"] = "the first column was taken as time"
    _map_names(out, [f.name for f in schema if f.name != time and (pa.types.is_floating(f.type)
                                                                     or pa.types.is_integer(f.type))], {})
    return out


def draft_tdms(path: Path, run_dir: Path) -> SourceDraft:
    """Sniff a TDMS file: the group that holds most mapped channels, waveform timing, unit strings."""
    from nptdms import TdmsFile

    out = SourceDraft(file=path.relative_to(run_dir).as_posix(), format="tdms")
    with TdmsFile.open(path) as tdms:
        groups = {g.name: {c.name: str(c.properties.get("unit_string", "") or "") for c in g.channels()}
                  for g in tdms.groups()}
        timing = {g.name: all("wf_increment" in c.properties for c in g.channels()) for g in tdms.groups()}
        rates = {(g.name, c.name): 1.0 / float(c.properties["wf_increment"]) for g in tdms.groups()
                 for c in g.channels() if float(c.properties.get("wf_increment") or 0) > 0}
    scores = {name: sum(match_signal(c) is not None for c in chans) for name, chans in groups.items()}
    main = max(scores, key=scores.get)
    if len(groups) > 1:
        out.keys["group"] = main
    if not timing[main]:
        time = next((c for c in groups[main] if TIME_NAMES.match(split_name(c)[0])), None)
        out.keys["time"] = time or next(iter(groups[main]))
        out.notes["time"] = "the channels carry no waveform timing: a time channel is needed"
    for name, chans in groups.items():
        _map_names(out, [c for c in chans if c != out.keys.get("time")], chans,
                   group=None if name == main else name)
    if timing[main]:  # each channel's own rate: the draft takes a source's from the one ingest reads it on
        for guess in out.channels:
            guess.rate_hz = rates.get((guess.group or main, guess.column))
    return out


def draft_mdf4(path: Path, run_dir: Path) -> SourceDraft:
    """Sniff an MDF4 file: channel names, the units it declares, and names in several groups."""
    from fieldtest.io.readers import mdf4

    out = SourceDraft(file=path.relative_to(run_dir).as_posix(), format="mdf4")
    with mdf4.opened(path) as mdf:  # an unfinalized file's copy goes to a folder removed even when the read fails
        units, groups, rates = {}, {}, {}
        for g, group in enumerate(mdf.groups):
            label = getattr(group.channel_group, "acq_name", "") or str(g)
            rate = None
            for ch in group.channels:
                if ch.name and ch.channel_type != 2:  # 2: the master (time) channel
                    units.setdefault(ch.name, ch.unit or "")
                    groups.setdefault(ch.name, []).append(label)
                    if ch.name not in rates:  # the group's rate from its first records, as ingest measures it
                        rate = rate or _measured_rate(list(mdf.get_master(g, record_count=2000)))
                        rates[ch.name] = rate
    _map_names(out, list(units), units)
    for guess in out.channels:
        guess.rate_hz = rates[guess.column]  # its first group's, as its group below
        if len(groups[guess.column]) > 1:
            guess.group = groups[guess.column][0]
            guess.sure = False
    return out


EN14363_NOTE = "EN 14363 names, Q vertical and Y lateral; fieldtest has P vertical and Q lateral, as the paper"


def _map_names(out: SourceDraft, names: list[str], declared: dict[str, str], *, group: str | None = None) -> None:
    """Map column names to signals, each by its name and the unit the file declares for it (a units row,
    a unit_string, an MDF4 unit), the force letters as the file's naming has them."""
    taken = out.signals()
    cells = {name: (declared.get(name) or "").strip("[]() ").lower() for name in names}
    units = {name: UNITS.get(cell) for name, cell in cells.items()}
    en14363 = en14363_names(names, units)
    for name in names:
        hit = match_signal(name, taken=taken, unit=units[name], en14363=en14363)
        if hit is None:
            out.unmapped.append(name)
            continue
        signal, unit_from_name, sure = hit
        taken.add(signal)
        # 'Grad' is degrees in German exports but gradians to pint: the draft writes the unit out
        out.channels.append(Guess(signal, name, units[name] or unit_from_name, sure, group=group,
                                  declared=units[name] is not None and cells[name] != "grad",
                                  note=EN14363_NOTE if en14363 and signal[0] in "PQ" else None))


# --- the draft ------------------------------------------------------------------------------


def sniff(path: Path, run_dir: Path) -> SourceDraft | None:
    """The source draft of one raw file, or None when the file is not a format fieldtest reads."""
    suffix = path.suffix.lower()
    if suffix in TEXT_SUFFIXES:
        return draft_text(path, run_dir)
    readers = {"parquet": draft_parquet, "tdms": draft_tdms, "mdf4": draft_mdf4}
    fmt = BINARY_FORMATS.get(suffix)
    return readers[fmt](path, run_dir) if fmt else None


