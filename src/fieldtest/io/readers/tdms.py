"""NI TDMS (LabVIEW, DAQmx, SignalExpress): channel groups, waveform timing, timestamp channels, unit strings.

TDMS timestamps are UTC by definition. Channels may come from several groups at other
rates; each is put on the time base of the source's own group (its ``time`` channel, else
the waveform timing of the first requested channel), never extrapolated past its own span.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np

from fieldtest.errors import IngestError
from fieldtest.io.quiet import quiet
from fieldtest.io.readers.base import (
    RawSource,
    Wanted,
    first_line,
    missing_column,
    numeric_time,
    onto,
    rate_of,
    seconds_from_stamps,
)
from fieldtest.io.runconfig import SourceSpec
from fieldtest.io.suggest import did_you_mean

#: LabVIEW's epoch: a wf_start_time there (or NI_ExpIsRelativeTime) marks relative timing.
_LABVIEW_EPOCH = np.datetime64("1904-01-01T00:00:00", "us")


def read(path: Path, spec: SourceSpec, wanted: list[Wanted], scratch: Path | None) -> RawSource:
    """Read ``wanted`` channels of a TDMS file onto one time base (npTDMS needs no ``scratch``)."""
    from nptdms import TdmsFile

    with quiet("nptdms"):
        try:
            tdms = TdmsFile.read(path)
        except Exception as exc:  # npTDMS raises bare ValueError/KeyError/struct.error on corruption
            raise IngestError(f"is not a readable TDMS file: {first_line(exc)}") from exc
        base_group = _group(tdms, spec.group or wanted[0].group, key="group")
        if spec.time:
            time, start = _time_channel(base_group, spec)
            base, time_group = None, base_group
        else:  # the first requested channel's own timing, in its own group when it names one
            time_group = _group(tdms, wanted[0].group, key=f"channels.{wanted[0].column}.group") \
                if wanted[0].group else base_group
            base = _channel(tdms, time_group, wanted[0])
            time, start = _waveform_time(base, spec)
        columns, units, dtypes, resampled = {}, {}, {}, {}
        for item in wanted:
            group = _group(tdms, item.group, key=f"channels.{item.column}.group") if item.group else base_group
            channel = _channel(tdms, group, item)
            data = channel[:]
            if np.issubdtype(data.dtype, np.datetime64):
                raise IngestError("holds timestamps, not measured values", column=item.column,
                                  hint="A timestamp channel belongs in 'time'.")
            values = np.asarray(data, dtype=np.float64)
            if channel is not base and not (group is time_group and values.size == time.size):
                t_own, own_start = _waveform_time(channel, spec)
                if start is not None and own_start is not None:
                    t_own = t_own + (own_start - start).total_seconds()
                if values.size != time.size or not np.array_equal(t_own, time):
                    resampled[item.column] = {"group": group.name, "rate_hz": rate_of(t_own),
                                              "samples": int(values.size)}
                    values = onto(time, t_own, values)
            columns[item.column] = values
            units[item.column] = str(channel.properties.get("unit_string", "") or "")
            dtypes[item.column] = str(data.dtype)
    if start is not None and start.tzinfo is None:
        start = start.replace(tzinfo=dt.UTC)
    return RawSource(time=time, columns=columns, start=start, units=units, dtypes=dtypes, resampled=resampled)


def _group(tdms, name: str | None, *, key: str):
    groups = [g.name for g in tdms.groups()]
    if name is not None:
        if name not in groups:
            raise IngestError(f"has no channel group {name!r}. {did_you_mean(name, groups)}",
                              hint=f"Check '{key}' in run.toml.")
        return tdms[name]
    if len(groups) == 1:
        return tdms[groups[0]]
    raise IngestError(f"has {len(groups)} channel groups; set 'group' in run.toml to one of "
                      + ", ".join(repr(g) for g in groups))


def _channel(tdms, group, item: Wanted):
    names = [c.name for c in group.channels()]
    if item.column not in names:
        elsewhere = [g.name for g in tdms.groups() if item.column in [c.name for c in g.channels()]]
        hint = (f"It is in group {elsewhere[0]!r}: set group = {elsewhere[0]!r} for this channel." if elsewhere
                else None)
        raise missing_column(item.column, names, f"channel in group {group.name!r}").within(hint=hint)
    return group[item.column]


def _time_channel(group, spec: SourceSpec) -> tuple[np.ndarray, dt.datetime | None]:
    names = [c.name for c in group.channels()]
    if spec.time not in names:
        raise missing_column(spec.time, names, "channel")
    data = group[spec.time][:]
    if np.issubdtype(data.dtype, np.datetime64):
        return seconds_from_stamps(data, column=spec.time)
    return numeric_time(data, unit=spec.time_unit, column=spec.time)


def _waveform_time(channel, spec: SourceSpec) -> tuple[np.ndarray, dt.datetime | None]:
    """Sample times from waveform properties: ``wf_start_offset + i × wf_increment``, and the absolute start."""
    props = channel.properties
    if "wf_increment" not in props:
        raise IngestError(
            "has no waveform timing (wf_increment) and run.toml names no 'time' channel",
            column=channel.name, hint="Set 'time' to the channel that holds time (seconds or timestamps).")
    try:
        increment = float(props["wf_increment"])
        offset = float(props.get("wf_start_offset", 0.0))  # SignalExpress often writes no offset
    except (TypeError, ValueError) as exc:
        raise IngestError(f"has waveform timing that is not a number: {first_line(exc)}", column=channel.name) from exc
    if not (np.isfinite(increment) and increment > 0):
        raise IngestError(f"has a waveform increment of {increment:g} s; it must be positive", column=channel.name)
    n = len(channel)
    time = offset + np.arange(n, dtype=np.float64) * increment
    return time, _absolute_start(props)


def _absolute_start(props) -> dt.datetime | None:
    stamp = props.get("wf_start_time")
    relative = bool(props.get("NI_ExpIsRelativeTime", False))
    if stamp is not None and not relative and np.datetime64(stamp, "us") != _LABVIEW_EPOCH:
        return np.datetime64(stamp, "us").astype(dt.datetime)
    # relative waveform timing: DAQmx logs the experiment's wall-clock start beside it
    stamp = props.get("NI_ExpStartTimeStamp")
    if stamp is not None:
        return np.datetime64(stamp, "us").astype(dt.datetime)
    return None
