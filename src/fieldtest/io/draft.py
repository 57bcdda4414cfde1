"""Draft a run.toml from the raw files in a folder: ``fieldtest init``.

Each file is sniffed for what run.toml needs to read it: for text exports the encoding,
delimiter, decimal mark, metadata lines, a units row, the time column and its unit or
date-time layout; for TDMS and MDF4 files the channel groups and the units the file
declares; for every format the sample rate. Columns are mapped to canonical signals by
their names and units ("Roll [°]" → roll in deg, "P_li kN" → P_left in kN). Every guess
fieldtest is not sure of is marked in the draft with a ``# CHECK`` comment, and keys only
the user can know (the leeward side, the vehicle) are named there.
"""

from __future__ import annotations

import codecs
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.core.signals import SIGNALS, required_signals, signals_for
from fieldtest.errors import IngestError

TEXT_SUFFIXES = (".csv", ".txt", ".tsv", ".dat", ".asc")
BINARY_FORMATS = {".parquet": "parquet", ".pq": "parquet", ".tdms": "tdms", ".mf4": "mdf4", ".mdf": "mdf4"}
_DELIMITERS = (",", ";", "\t", "|")
_NUMBER = re.compile(r"^[+-]?(\d+([.,]\d*)?|[.,]\d+)([eE][+-]?\d+)?$")
_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(:\d{2}([.,]\d+)?)?(Z|[+-]\d{2}:?\d{2})?$")
_DMY = re.compile(r"^\d{2}\.\d{2}\.\d{4} \d{2}:\d{2}:\d{2}([.,]\d+)?$")
_TIME_NAMES = re.compile(r"^(time|zeit|t|timestamp|datetime|date_time|zeitstempel|temps|tiempo|abs_time)$")

#: Units as they appear in names and units rows, in pint's spelling.
_UNITS = {"kn": "kN", "n": "N", "deg": "deg", "°": "deg", "grad": "deg", "rad": "rad", "mrad": "mrad",
          "mm": "mm", "m": "m", "cm": "cm", "ms2": "m/s^2", "m/s2": "m/s^2", "m/s^2": "m/s^2", "m/s²": "m/s^2",
          "mps2": "m/s^2", "g": "g0", "g0": "g0", "kmh": "km/h", "km/h": "km/h", "kph": "km/h", "ms": "m/s",
          "m/s": "m/s", "mps": "m/s", "v": "V", "volt": "V", "volts": "V", "km": "km", "s": "s"}
_TIME_UNITS = {"s": "s", "sec": "s", "ms": "ms", "us": "us", "µs": "us", "ns": "ns"}

#: Words that name a signal, each with the side words it needs (left/right), tried in order.
_SIDE = {"left": ("left", "li", "l", "links", "lh"), "right": ("right", "re", "r", "rechts", "rh")}
_WORDS: list[tuple[str, tuple[str, ...], tuple[str, ...]]] = [
    # signal, words that name it (any), words that must also appear (all groups, one of each)
    ("dz_sec", ("dzsec", "dz_sec", "dzs"), ()),
    ("dz_pri", ("dzpri", "dz_pri", "dzp"), ()),
    ("dy_sec", ("dysec", "dy_sec", "dys"), ()),
    ("dy_pri", ("dypri", "dy_pri", "dyp"), ()),
    ("ay_bogie", ("ay_bogie", "aybogie", "ay_dg", "ay_frame", "bogie", "drehgestell"), ()),
    ("ay_wheelset", ("ay_wheelset", "ay_axlebox", "ay_axle", "axlebox", "radsatz", "wheelset", "achslager"), ()),
    ("P", ("p", "fz", "q_vert", "vertical_force"), ()),
    ("Q", ("q", "fy", "lateral_force"), ()),
    ("roll", ("roll", "wank", "wankwinkel", "rollwinkel", "phi", "theta"), ()),
    ("lateral", ("lateral", "lat", "quer", "querversatz", "ycg", "y_cg", "y"), ()),
    ("yaw", ("yaw", "gier", "psi"), ()),
    ("pitch", ("pitch", "nick"), ()),
    ("vertical", ("vertical", "hub", "zcg", "z_cg", "z"), ()),
    ("speed", ("speed", "velocity", "v", "geschwindigkeit", "vehiclespeed"), ()),
    ("position", ("position", "pos", "km", "kilometre", "kilometer", "odometer"), ()),
    ("sync", ("sync", "pps", "pulse", "trigger", "ttl"), ()),
    ("wind_direction", ("wind_dir", "wind_direction", "winddir", "windrichtung"), ()),
    ("wind_speed", ("wind_speed", "windspeed", "wind_ms", "wind", "anemometer"), ()),
]


_BY_LOWER = {name.lower(): name for name in SIGNALS}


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


def _split_name(name: str) -> tuple[str, str | None]:
    """'Roll [°]' → ('roll', 'deg'); 'P_left_kN' → ('p_left', 'kN'); 'lateral mm' → ('lateral', 'mm')."""
    text = name.strip().strip('"')
    unit = None
    bracket = re.search(r"[\[(]([^\])]+)[\])]\s*$", text)
    if bracket:
        unit = _UNITS.get(bracket.group(1).strip().lower())
        text = text[: bracket.start()].strip()
    base = text.lower()
    if unit is None:
        m = re.search(r"[ _.-]([a-zµ°/0-9^²]+)$", base)
        if m and m.group(1) in _UNITS and base[: m.start()]:
            unit, base = _UNITS[m.group(1)], base[: m.start()]
    return base.strip(" _-."), unit


def _tokens(base: str) -> list[str]:
    return [t for t in re.split(r"[^a-z0-9]+", base) if t]


def match_signal(name: str, *, taken: set[str] = frozenset()) -> tuple[str, str | None, bool] | None:
    """The canonical signal a column name most likely holds: (signal, unit from the name, sure).

    ``sure`` is True only when the name is the signal's own (``P_left_kN``, ``roll_deg``).
    """
    base, unit = _split_name(name)
    exact = _BY_LOWER.get(base.replace(" ", "_"))
    if exact is not None and exact not in taken:
        return exact, unit, True
    tokens = _tokens(base)
    joined = "_".join(tokens)
    side = next((s for s, words in _SIDE.items() if any(t in words for t in tokens[1:] or tokens)), None)
    for signal, words, _ in _WORDS:
        if not (joined in words or any(t in words for t in tokens) or any(w in joined for w in words if len(w) > 3)):
            continue
        if signal in ("P", "Q", "dz_sec", "dz_pri"):
            if side is None:
                continue
            signal = f"{signal}_{side}"
        if signal in SIGNALS and signal not in taken:
            return signal, unit, False
    return None


# --- text exports -------------------------------------------------------------------------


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
    return bool(_NUMBER.match(cell) or _ISO.match(cell) or _DMY.match(cell))


def _layout(lines: list[str]) -> tuple[str, int, bool] | None:
    """(delimiter, header line index, units row) of the first line followed by numeric rows."""
    best = None
    for delimiter in _DELIMITERS:
        for i, line in enumerate(lines[:60]):
            names = _cells(line, delimiter)
            if len(names) < 2 or any(_NUMBER.match(n) for n in names if n):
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
    time_i = next((i for i, n in enumerate(names) if _TIME_NAMES.match(_split_name(n)[0].replace(" ", "_"))), 0)
    out.keys["time"] = names[time_i]
    if not _TIME_NAMES.match(_split_name(names[time_i])[0]):
        out.notes["time"] = "the first column was taken as time"
    first = data[0][time_i] if data else ""
    if _DMY.match(first):
        out.keys["time_format"] = "%d.%m.%Y %H:%M:%S" + (",%f" if "," in first else ".%f" if "." in first else "")
    elif not _ISO.match(first):
        declared = _TIME_UNITS.get((units[time_i] or "").strip("[]() ").lower()) or _TIME_UNITS.get(
            (_split_name(names[time_i])[1] or "").lower())
        values = [float(r[time_i].replace(",", ".")) for r in data if _NUMBER.match(r[time_i])]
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
        unit_row = _UNITS.get((units[i] or "").strip("[]() ").lower()) if units_row else None
        taken.add(signal)
        out.channels.append(Guess(signal, name, unit_row or unit_from_name, sure, declared=unit_row is not None))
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
    by_name = [n for n in schema.names if _TIME_NAMES.match(_split_name(n)[0])]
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
        time = next((c for c in groups[main] if _TIME_NAMES.match(_split_name(c)[0])), None)
        out.keys["time"] = time or next(iter(groups[main]))
        out.notes["time"] = "the channels carry no waveform timing: a time channel is needed"
    for name, chans in groups.items():
        _map_names(out, [c for c in chans if c != out.keys.get("time")], chans,
                   group=None if name == main else name)
    return out


def draft_mdf4(path: Path, run_dir: Path) -> SourceDraft:
    """Sniff an MDF4 file: channel names, the units it declares, and names in several groups."""
    from asammdf import MDF

    from fieldtest.io.readers.base import quiet

    out = SourceDraft(file=path.relative_to(run_dir).as_posix(), format="mdf4")
    with quiet("asammdf"):
        mdf = MDF(path)
        try:
            units, groups = {}, {}
            for g, group in enumerate(mdf.groups):
                label = getattr(group.channel_group, "acq_name", "") or str(g)
                for ch in group.channels:
                    if ch.name and ch.channel_type != 2:  # 2: the master (time) channel
                        units.setdefault(ch.name, ch.unit or "")
                        groups.setdefault(ch.name, []).append(label)
        finally:
            mdf.close()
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
        unit = _UNITS.get((declared.get(name) or "").strip("[]() ").lower())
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


def draft_run(run_dir: Path) -> tuple[str, list[str]]:
    """A commented draft run.toml for the raw files in ``run_dir``, and what the user must still do.

    Raises
    ------
    IngestError
        When no file in the folder can be read as a wheelset or posture log.
    """
    drafts, skipped = [], []
    for path in sorted(p for p in run_dir.iterdir() if p.is_file() and p.name != "run.toml"):
        try:
            found = sniff(path, run_dir)
        except IngestError as exc:
            skipped.append(f"{path.name}: {exc.message}")
            continue
        except Exception as exc:  # a file no reader can open is reported, not a crash
            skipped.append(f"{path.name}: cannot be read ({type(exc).__name__}: {exc})")
            continue
        if found is not None and found.channels:
            drafts.append(found)
    sources: dict[str, SourceDraft] = {}
    for d in drafts:
        names = d.signals()
        role = "wheelset" if {"P_left", "P_right"} & names else "posture" if {"roll", "lateral"} & names else None
        if role and role not in sources:
            allowed = signals_for(role)  # a posture file's speed channel is no posture signal
            d.unmapped += [f"{g.column} ({g.signal}, not a {role} signal)" for g in d.channels if g.signal not in allowed]
            d.channels = [g for g in d.channels if g.signal in allowed]
            sources[role] = d
    if "posture" not in sources:
        raise IngestError("holds no file with a posture log (roll and lateral) that fieldtest can map",
                          file=str(run_dir), hint="Name the columns in run.toml by hand (docs/run-toml.md).")
    todo = []
    lines = [f"# run.toml drafted by `fieldtest init` from the files in this folder.",
             "# Lines marked CHECK are guesses; docs/run-toml.md explains every key.",
             "",
             'leeward_side = "right"  # CHECK: the side the crosswind blows toward, "right" or "left"',
             '# vehicle = "crh380a"   # a vehicle name or file, for the analytic coefficients',
             "# description = \"\"", ""]
    todo.append("leeward_side: the side the crosswind blows toward")
    for role in ("wheelset", "posture"):
        if role in sources:
            lines += _source_lines(role, sources[role], todo)
    for s in skipped:
        lines.append(f"# skipped {s}")
    return "\n".join(lines).rstrip() + "\n", todo


def _toml(value: object) -> str:
    """A TOML value; strings with JSON's escapes (valid in TOML), so a tab reads as \\t."""
    import json

    import tomli_w

    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def _source_lines(role: str, d: SourceDraft, todo: list[str]) -> list[str]:
    lines = [f"[sources.{role}]", f"format = {_toml(d.format)}", f"file = {_toml(d.file)}"]
    for key, value in d.keys.items():
        note = d.notes.get(key)
        lines.append(f"{key} = {_toml(value)}" + (f"  # CHECK: {note}" if note else ""))
    if d.rate_hz and abs(d.rate_hz / 260.0 - 1) > 0.02:
        lines.append(f"nominal_rate_hz = {round(d.rate_hz, 3):g}  # CHECK: measured from the first rows")
    lines.append("# start = 2016-05-12T14:03:11.250  # the wall-clock time of time 0, if the file has none")
    missing = [s for s in required_signals(role) if s not in d.signals()]
    for signal in missing:
        todo.append(f"[sources.{role}.channels.{signal}]: no column maps to it")
    for g in d.channels:
        lines.append("")
        lines.append(f"[sources.{role}.channels.{g.signal}]")
        lines.append(f"column = {_toml(g.column)}" + ("" if g.sure else "  # CHECK: matched by its name"))
        if g.group:
            lines.append(f"group = {_toml(g.group)}")
        if g.unit and not g.declared:
            lines.append(f"unit = {_toml(g.unit)}")
        elif not g.unit:
            lines.append(f"# unit = \"...\"  # CHECK: fill in the unit of {g.column!r}")
            todo.append(f"[sources.{role}.channels.{g.signal}] unit")
    for signal in missing:
        lines += ["", f"# [sources.{role}.channels.{signal}]  # CHECK: required; no column maps to it",
                  '# column = "..."', '# unit = "..."']
    if d.unmapped:
        lines.append(f"# not mapped: {', '.join(d.unmapped)}")
    lines.append("")
    return lines
