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

from dataclasses import replace
from pathlib import Path

from fieldtest.core.signals import required_signals, signals_for
from fieldtest.errors import IngestError
from fieldtest.io.draft_names import match_signal
from fieldtest.io.draft_sniff import SourceDraft, sniff
from fieldtest.io.runconfig import data_files

__all__ = ["draft_run", "match_signal", "sniff"]

#: The signals that make a file a source: wheel forces, a wheelset log; roll or lateral, a posture log.
_ROLES = {"wheelset": {"P_left", "P_right"}, "posture": {"roll", "lateral"}}


def draft_run(run_dir: Path) -> tuple[str, list[str]]:
    """A commented draft run.toml for the raw files in ``run_dir``, and what the user must still do.

    Raises
    ------
    IngestError
        When no file in the folder can be read as a wheelset or posture log.
    """
    drafts, skipped = [], []
    for path in data_files(run_dir):
        try:
            found = sniff(path, run_dir)
        except IngestError as exc:
            skipped.append(f"{path.name}: {exc.message}")
            continue
        except Exception as exc:  # a file no reader can open is reported, not a crash
            skipped.append(f"{path.name}: cannot be read ({type(exc).__name__}: {exc})")
            continue
        if found is None:
            continue
        if found.channels:
            drafts.append(found)
        else:  # a file of a format fieldtest reads whose names it cannot map is named, never dropped unsaid
            skipped.append(f"{path.name}: no column name maps to a signal ({_names(found.unmapped)}); name them in "
                           "[sources.<source>.channels.<signal>] by hand")
    sources: dict[str, SourceDraft] = {}
    for d in drafts:
        names = d.signals()
        roles = [role for role, needs in _ROLES.items() if needs & names]  # one DAQ's file may hold both logs
        if not roles:
            skipped.append(f"{d.file}: maps only to {', '.join(sorted(names))}, neither wheel forces (P) nor posture "
                           "(roll, lateral)")
            continue
        # each channel goes to the first of the file's roles that has it: a posture file's speed is no posture
        # signal, and a file with both logs gives its speed to the wheelset
        owner = {g.column: next((r for r in roles if g.signal in signals_for(r)), None) for g in d.channels}
        extra = [f"{g.column} ({g.signal}, not a {' or '.join(roles)} signal)" for g in d.channels
                 if owner[g.column] is None]
        for role in roles:
            if role in sources:
                skipped.append(f"{d.file}: another {role} log; {sources[role].file} was taken. Swap them in run.toml "
                               "if this is the one")
                continue
            mine = [g for g in d.channels if owner[g.column] == role]
            keys, groups = dict(d.keys), {g.group for g in mine}
            if "group" in keys and len(groups) == 1 and None not in groups:  # all in a group of their own
                keys["group"] = groups.pop()
                mine = [replace(g, group=None) for g in mine]
            sources[role] = replace(d, channels=mine, unmapped=d.unmapped + extra, keys=keys, notes=dict(d.notes),
                                    rate_hz=_base_rate(mine, role) or d.rate_hz)
            extra = []  # named once, under the file's first source
    if "posture" not in sources:
        why = f" (skipped {'; '.join(skipped)})" if skipped else ""  # a file that could not be read says why
        raise IngestError(f"holds no file with a posture log (roll and lateral) that fieldtest can map{why}",
                          file=str(run_dir), hint="Name the columns in run.toml by hand (docs/run-toml.md).")
    todo = []
    lines = ["# run.toml drafted by `fieldtest init` from the files in this folder.",
             "# Lines marked CHECK are guesses; docs/run-toml.md explains every key.",
             "",
             'leeward_side = "right"  # CHECK: the side the crosswind blows toward, "right" or "left"',
             '# vehicle = "crh380a"   # a vehicle name or file, for the analytic coefficients',
             "# description = \"\"", ""]
    todo.append("leeward_side: the side the crosswind blows toward")
    if "wheelset" not in sources:
        todo.append("[sources.wheelset]: no file with wheel forces (P_left, P_right) was found; `fieldtest run` needs "
                    "one to calibrate, `fieldtest predict` and `monitor` need the posture alone")
    for role in ("wheelset", "posture"):
        if role in sources:
            lines += _source_lines(role, sources[role], todo)
    if "wheelset" in sources and sources["wheelset"].file == sources["posture"].file:
        at = lines.index("[sources.posture]")
        lines[at:at] = ["# The posture is in the wheelset's file: one acquisition system, one clock, which sync",
                        "# takes as it is (no offset to find). If the file was merged afterwards from two systems'",
                        '# logs, set method = "pulse" or "xcorr" under [sync] in fieldtest.toml.']
    for s in skipped:
        lines.append(f"# skipped {s}")
    return "\n".join(lines).rstrip() + "\n", todo


def _base_rate(channels: list, role: str) -> float | None:
    """The rate of the channel whose time base ingest reads the source on, its first required signal
    (else its first channel), when a binary file gives each channel's own rate."""
    required = required_signals(role)
    first = next((g for g in channels if g.signal in required), channels[0] if channels else None)
    return first.rate_hz if first is not None else None


def _names(names: list[str], most: int = 6) -> str:
    shown = ", ".join(repr(n) for n in names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "") if names else "no columns"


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
    if d.start is not None:  # a TOML date-time, local when the file gives no offset
        stamp, line = d.start
        notes = "" if stamp.tzinfo else "; without an offset it is in `timezone`, else UTC"
        if d.rate_hz and abs(d.first_time_s) * d.rate_hz > 0.5:  # time 0 is not the first row
            notes += (f"; start is the time of time 0, and the first row is at {d.first_time_s:g} s: if the line "
                      f"gives the first row's time, subtract {d.first_time_s:g} s")
        spec = "milliseconds" if stamp.microsecond % 1000 == 0 else "microseconds"
        shown = line.replace("\t", "\\t")  # a comment holds no tab that would not be seen
        lines.append(f"start = {stamp.isoformat(timespec=spec)}  # CHECK: from the file: {shown}{notes}")
    else:
        lines.append("# start = 2016-05-12T14:03:11.250  # the wall-clock time of time 0, if the file has none")
    missing = [s for s in required_signals(role) if s not in d.signals()]
    for signal in missing:
        todo.append(f"[sources.{role}.channels.{signal}]: no column maps to it")
    for g in d.channels:
        lines.append("")
        lines.append(f"[sources.{role}.channels.{g.signal}]")
        check = g.note or ("" if g.sure else "matched by its name")
        lines.append(f"column = {_toml(g.column)}" + (f"  # CHECK: {check}" if check else ""))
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
