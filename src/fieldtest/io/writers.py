"""Write run folders exactly as docs/run-toml.md describes them, in any raw format.

The simulator writes its campaigns with this module, and the tests write their fixtures
with it, so every reader is exercised against files made the way acquisition systems make
them: a ``run.toml`` plus one file per source, in the units a DAQ would log.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.io.store import atomic_file, atomic_path, write_bytes
from fieldtest.io.units import signal_conversion

#: Formats a run folder can be written in. ``csv-eu`` is ';' with a decimal comma and two
#: metadata lines above the header, as European DAQ software writes it.
FORMATS = ("csv", "csv-eu", "parquet", "tdms", "mdf4")

#: The column name and unit each canonical signal is logged under in written files.
RAW_CHANNELS: dict[str, tuple[str, str]] = {
    "P_left": ("P_left_kN", "kN"), "P_right": ("P_right_kN", "kN"),
    "Q_left": ("Q_left_kN", "kN"), "Q_right": ("Q_right_kN", "kN"),
    "ay_bogie": ("ay_bogie_ms2", "m/s^2"), "ay_wheelset": ("ay_axlebox_ms2", "m/s^2"),
    "dz_sec_left": ("dz_sec_left_mm", "mm"), "dz_sec_right": ("dz_sec_right_mm", "mm"),
    "dz_pri_left": ("dz_pri_left_mm", "mm"), "dz_pri_right": ("dz_pri_right_mm", "mm"),
    "dy_sec": ("dy_sec_mm", "mm"), "dy_pri": ("dy_pri_mm", "mm"),
    "speed": ("speed_kmh", "km/h"), "position": ("position_km", "km"),
    "sync": ("sync_V", "V"),
    "roll": ("roll_deg", "deg"), "lateral": ("lateral_mm", "mm"),
    "yaw": ("yaw_deg", "deg"), "pitch": ("pitch_deg", "deg"), "vertical": ("vertical_mm", "mm"),
    "wind_speed": ("wind_speed_ms", "m/s"), "wind_direction": ("wind_dir_deg", "deg"),
}

_EXT = {"csv": "csv", "csv-eu": "csv", "parquet": "parquet", "tdms": "tdms", "mdf4": "mf4"}


@dataclass
class SourceData:
    """One source to write: its own clock's time, and canonical signals in internal units."""

    time_s: np.ndarray
    signals: dict[str, np.ndarray]
    start: dt.datetime | None = None
    channels: dict[str, tuple[str, str]] = field(default_factory=dict)

    def channel(self, signal: str) -> tuple[str, str]:
        """(column, unit) that ``signal`` is logged under."""
        return self.channels.get(signal, RAW_CHANNELS[signal])


def _to_raw(signal: str, values: np.ndarray, unit: str) -> np.ndarray:
    scale, offset = signal_conversion(signal, unit)
    return (np.asarray(values, dtype=float) - offset) / scale


def _is_uniform(t: np.ndarray) -> bool:
    dt_ = np.diff(t)
    return bool(dt_.size) and float(np.ptp(dt_)) < 1e-9 * max(1.0, float(t[-1] - t[0]))


def write_run(
    folder: Path,
    sources: dict[str, SourceData],
    *,
    fmt: str = "csv",
    leeward_side: str = "right",
    vehicle: str | None = None,
    run_id: str | None = None,
    train_speed_kmh: float | None = None,
    description: str = "",
    binary_dtype: str = "float64",
    csv_decimals: int = 9,
) -> Path:
    """Write a run folder: ``run.toml`` plus one file per source in format ``fmt``.

    ``binary_dtype`` is the sample type of data channels in parquet, tdms and mdf4 files
    (``float32`` is what most DAQ systems log); time is always float64. CSV files hold
    ``csv_decimals`` decimals in the logged unit. Returns the folder.
    Raises ``ValueError`` for an unknown format.
    """
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r} is not one of {FORMATS}")
    import tomli_w

    folder.mkdir(parents=True, exist_ok=True)
    doc: dict = {}
    if run_id:
        doc["run_id"] = run_id
    if vehicle:
        doc["vehicle"] = vehicle
    if train_speed_kmh is not None:
        doc["train_speed_kmh"] = float(train_speed_kmh)
    doc["leeward_side"] = leeward_side
    if description:
        doc["description"] = description
    doc["sources"] = {}
    for name, data in sources.items():
        doc["sources"][name] = _write_source(folder, name, data, fmt, np.dtype(binary_dtype), csv_decimals)
    write_bytes(folder / "run.toml", tomli_w.dumps(doc).encode("utf-8"))
    return folder


def _write_source(folder: Path, name: str, data: SourceData, fmt: str, dtype: np.dtype, csv_decimals: int) -> dict:
    file = f"{name}.{_EXT[fmt]}"
    raw = {data.channel(s)[0]: _to_raw(s, v, data.channel(s)[1]) for s, v in data.signals.items()}
    if fmt not in ("csv", "csv-eu"):
        raw = {k: v.astype(dtype) for k, v in raw.items()}
    spec: dict = {"format": "csv" if fmt == "csv-eu" else fmt, "file": file}
    time_name = "time_s"
    uniform = _is_uniform(data.time_s)
    if fmt in ("csv", "csv-eu"):
        _write_csv(folder / file, data.time_s, raw, european=fmt == "csv-eu", source=name, decimals=csv_decimals)
        spec["time"] = time_name
        if fmt == "csv-eu":
            spec.update(delimiter=";", decimal=",", skip_rows=2)
    elif fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        with atomic_file(folder / file) as fh:
            pq.write_table(pa.table({time_name: data.time_s, **raw}), fh)
        spec["time"] = time_name
    elif fmt == "tdms":
        _write_tdms(folder / file, data.time_s, raw, uniform=uniform, start=data.start)
        spec["group"] = "log"
        if not uniform:
            spec["time"] = time_name
    else:
        _write_mdf4(folder / file, data.time_s, raw, {data.channel(s)[0]: data.channel(s)[1] for s in data.signals},
                    start=data.start)
    if data.start is not None:
        spec["start"] = data.start
    spec["channels"] = {s: {"column": data.channel(s)[0], "unit": data.channel(s)[1]} for s in data.signals}
    return spec


def _write_csv(path: Path, time_s: np.ndarray, raw: dict[str, np.ndarray], *, european: bool, source: str,
               decimals: int) -> None:
    import polars as pl

    frame = pl.DataFrame({"time_s": np.asarray(time_s, dtype=float), **raw})
    with atomic_file(path) as fh:
        if european:
            fh.write(f"Messung;{source}\nErstellt;fieldtest\n".encode())
        frame.write_csv(fh, separator=";" if european else ",", decimal_comma=european, float_precision=decimals)


def _write_tdms(path: Path, time_s: np.ndarray, raw: dict[str, np.ndarray], *, uniform: bool,
                start: dt.datetime | None) -> None:
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    props = {}
    if uniform:
        props = {"wf_start_offset": float(time_s[0]), "wf_increment": float(time_s[1] - time_s[0]),
                 "wf_samples": int(time_s.size)}
        if start is not None:
            props["wf_start_time"] = np.datetime64(start, "us")
    channels = [ChannelObject("log", name, np.asarray(v), properties=props) for name, v in raw.items()]
    if not uniform:
        channels.insert(0, ChannelObject("log", "time_s", np.asarray(time_s, dtype=np.float64)))
    with atomic_file(path) as fh:
        with TdmsWriter(fh) as writer:
            writer.write_segment([GroupObject("log"), *channels])


def _write_mdf4(path: Path, time_s: np.ndarray, raw: dict[str, np.ndarray], units: dict[str, str],
                *, start: dt.datetime | None) -> None:
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_blocks import FileHistory

    from fieldtest import __version__

    stamp = (start or dt.datetime(1980, 1, 1)).replace(tzinfo=dt.UTC)
    mdf = MDF(version="4.10")
    mdf.header.start_time = stamp
    # Our own file-history block, stamped with the start time rather than the wall clock,
    # so that the same inputs give the same bytes.
    history = FileHistory()
    history.abs_time = int(stamp.timestamp()) * 10**9  # asammdf 8.8 ignores the abs_time keyword
    history.comment = (f"<FHcomment><TX>created</TX><tool_id>fieldtest</tool_id>"
                       f"<tool_vendor>fieldtest</tool_vendor><tool_version>{__version__}</tool_version></FHcomment>")
    mdf.file_history.append(history)
    mdf.append([Signal(np.asarray(v), np.asarray(time_s, dtype=np.float64), name=n, unit=units[n])
                for n, v in raw.items()], comment="fieldtest")
    with atomic_path(path) as tmp:
        mdf.save(tmp, overwrite=True, add_history_block=False)
    mdf.close()
