"""Sniff one raw file for what run.toml needs to read it, per format (``fieldtest init``)."""

from __future__ import annotations

import codecs
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.draft_names import TIME_NAMES, TIME_UNITS, UNITS, match_signal, split_name
from fieldtest.io.readers.csv import DELIMITERS, NUMBER

TEXT_SUFFIXES = (".csv", ".txt", ".tsv", ".dat", ".asc")
BINARY_FORMATS = {".parquet": "parquet", ".pq": "parquet", ".tdms": "tdms", ".mf4": "mdf4", ".mdf": "mdf4"}
_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(:\d{2}([.,]\d+)?)?(Z|[+-]\d{2}:?\d{2})?$")
_DMY = re.compile(r"^\d{2}\.\d{2}\.\d{4} \d{2}:\d{2}:\d{2}([.,]\d+)?$")


@dataclass
class Guess:
    """One mapped channel: the signal, its column (and group), its unit and how sure the guess is."""

    signal: str
    column: str
    unit: str | None
    sure: bool
    group: str | None = None
    declared: bool = False  # the unit comes from the file (a units row, unit_string, an MDF4 unit)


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
    if _DMY.match(first):
        out.keys["time_format"] = "%d.%m.%Y %H:%M:%S" + (",%f" if "," in first else ".%f" if "." in first else "")
    elif not _ISO.match(first):
        declared = TIME_UNITS.get((units[time_i] or "").strip("[]() ").lower()) or TIME_UNITS.get(
            (split_name(names[time_i])[1] or "").lower())
        values = [float(r[time_i].replace(",", ".")) for r in data if NUMBER.match(r[time_i])]
        unit = declared or _time_unit_from_steps(values)
        if unit != "s":
            out.keys["time_unit"] = unit
            if not declared:
                out.notes["time_unit"] = f"from the sample step: {unit} gives a plausible rate"
        out.rate_hz = _rate(values, unit)
    taken: set[str] = set()
    for i, name in enumerate(names):
        if i == time_i or not name:
            continue
        hit = match_signal(name, taken=taken)
        if hit is None:
            out.unmapped.append(name)
            continue
        signal, unit_from_name, sure = hit
        cell = (units[i] or "").strip("[]() ").lower() if units_row else ""
        unit_row = UNITS.get(cell) if cell else None
        taken.add(signal)
        # 'Grad' is degrees in German exports but gradians to pint: the draft writes the unit out
        out.channels.append(Guess(signal, name, unit_row or unit_from_name, sure,
                                  declared=unit_row is not None and cell != "grad"))
    return out


def _time_unit_from_steps(values: list[float]) -> str:
    """The time unit in which the median step gives a rate between 1 Hz and 100 kHz (seconds first)."""
    if len(values) < 2:
        return "s"
    step = float(np.median(np.diff(values)))
    for unit, factor in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9)):
        if step > 0 and 1.0 <= 1.0 / (step * factor) <= 1e5:
            return unit
    return "s"


def _rate(values: list[float], unit: str) -> float | None:
    if len(values) < 2:
        return None
    step = float(np.median(np.diff(values))) * {"s": 1, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}[unit]
    return 1.0 / step if step > 0 else None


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
    return out


def draft_mdf4(path: Path, run_dir: Path) -> SourceDraft:
    """Sniff an MDF4 file: channel names, the units it declares, and names in several groups."""
    from fieldtest.io.readers import mdf4

    out = SourceDraft(file=path.relative_to(run_dir).as_posix(), format="mdf4")
    with mdf4.opened(path) as mdf:  # an unfinalized file's copy goes to a folder removed even when the read fails
        units, groups = {}, {}
        for g, group in enumerate(mdf.groups):
            label = getattr(group.channel_group, "acq_name", "") or str(g)
            for ch in group.channels:
                if ch.name and ch.channel_type != 2:  # 2: the master (time) channel
                    units.setdefault(ch.name, ch.unit or "")
                    groups.setdefault(ch.name, []).append(label)
    _map_names(out, list(units), units)
    for guess in out.channels:
        if len(groups[guess.column]) > 1:
            guess.group = groups[guess.column][0]
            guess.sure = False
    return out


def _map_names(out: SourceDraft, names: list[str], declared: dict[str, str], *, group: str | None = None) -> None:
    taken = out.signals()
    for name in names:
        hit = match_signal(name, taken=taken)
        if hit is None:
            out.unmapped.append(name)
            continue
        signal, unit_from_name, sure = hit
        unit = UNITS.get((declared.get(name) or "").strip("[]() ").lower())
        taken.add(signal)
        out.channels.append(Guess(signal, name, unit or unit_from_name, sure, group=group, declared=unit is not None))


# --- the draft ------------------------------------------------------------------------------


def sniff(path: Path, run_dir: Path) -> SourceDraft | None:
    """The source draft of one raw file, or None when the file is not a format fieldtest reads."""
    suffix = path.suffix.lower()
    if suffix in TEXT_SUFFIXES:
        return draft_text(path, run_dir)
    readers = {"parquet": draft_parquet, "tdms": draft_tdms, "mdf4": draft_mdf4}
    fmt = BINARY_FORMATS.get(suffix)
    return readers[fmt](path, run_dir) if fmt else None


