"""TDMS, MDF4 and Parquet files as LabVIEW, DAQmx, vehicle loggers and pandas write them.

Each file is written with the real library (npTDMS, asammdf, pyarrow) or is one of the
test files npTDMS ships; the tests check the numbers that come out: rows, rate, start,
values after scale and units, and what was interpolated from another rate.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pytest
from daq import START, error_of, ingest, nptdms_data, posture_signals, write_run
from synth import read_binary

from fieldtest.errors import IngestError
from fieldtest.io.runconfig import SourceSpec

T, ROLL, LAT = posture_signals()
UTC_START = START.replace(tzinfo=dt.UTC)
CHANNELS = {"roll": {"column": "roll", "unit": "deg"}, "lateral": {"column": "lateral", "unit": "m"}}


def _posture(fmt, file, channels=None, **keys):
    return {"posture": {"format": fmt, "file": file, **keys, "channels": channels or CHANNELS}}


def _check(tables, *, start=UTC_START, n=T.size, time_atol=1e-6):
    cols, meta = tables["posture"]
    assert cols["time_s"].size == n
    np.testing.assert_allclose(cols["time_s"], T[:n], rtol=0, atol=time_atol)  # stamps hold whole microseconds
    np.testing.assert_allclose(cols["roll_deg"], ROLL[:n], rtol=0, atol=1e-12)
    np.testing.assert_allclose(cols["lateral_m"], LAT[:n], rtol=0, atol=1e-12)
    assert (dt.datetime.fromisoformat(meta["start"]) if meta["start"] else None) == start
    return cols, meta


# --- TDMS ----------------------------------------------------------------------------


def _tdms(path: Path, groups: dict[str, list]) -> None:
    from nptdms import GroupObject, TdmsWriter

    with TdmsWriter(path) as writer:
        writer.write_segment([obj for name, channels in groups.items()
                              for obj in (GroupObject(name), *channels)])


def test_tdms_timestamp_time_channel(tmp_path):
    from nptdms import ChannelObject

    run = tmp_path / "R"
    run.mkdir()
    stamps = np.datetime64(START, "us") + (T * 1e6).round().astype("timedelta64[us]")
    _tdms(run / "p.tdms", {"log": [ChannelObject("log", "Time", stamps), ChannelObject("log", "roll", ROLL),
                                   ChannelObject("log", "lateral", LAT)]})
    outcome, tables = ingest(write_run(run, _posture("tdms", "p.tdms", time="Time")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables, time_atol=2e-6)  # TDMS stamps are UTC, in 2^-64 s: npTDMS gives them to about a microsecond


def test_tdms_waveform_timing_without_a_start_offset(tmp_path):
    # as SignalExpress writes it: wf_increment and wf_start_time, no wf_start_offset
    from nptdms import ChannelObject

    run = tmp_path / "R"
    run.mkdir()
    props = {"wf_increment": 1 / 260, "wf_start_time": np.datetime64(START, "us"), "unit_string": "deg"}
    _tdms(run / "p.tdms", {"Untitled": [ChannelObject("Untitled", "roll", ROLL, properties=props),
                                        ChannelObject("Untitled", "lateral", LAT, properties={**props,
                                                                                              "unit_string": "m"})]})
    channels = {"roll": {"column": "roll"}, "lateral": {"column": "lateral"}}  # units from unit_string
    outcome, tables = ingest(write_run(run, _posture("tdms", "p.tdms", channels)), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _, meta = _check(tables)
    assert meta["logged_units"] == {"roll": "deg", "lateral": "m"}


def test_tdms_unit_string_in_rad_against_deg_fails(tmp_path):
    from nptdms import ChannelObject

    run = tmp_path / "R"
    run.mkdir()
    props = {"wf_increment": 1 / 260, "wf_start_offset": 0.0}
    _tdms(run / "p.tdms", {"g": [ChannelObject("g", "roll", np.deg2rad(ROLL), properties={**props, "unit_string": "rad"}),
                                 ChannelObject("g", "lateral", LAT, properties=props)]})
    outcome, _ = ingest(write_run(run, _posture("tdms", "p.tdms")), tmp_path / "out")
    assert "declares roll in 'rad' but run.toml says unit = 'deg'" in error_of(outcome)


def test_tdms_channel_from_a_slower_group_is_interpolated_not_extrapolated(tmp_path):
    from nptdms import ChannelObject

    run = tmp_path / "R"
    run.mkdir()
    fast = {"wf_increment": 1 / 260, "wf_start_offset": 0.0, "wf_start_time": np.datetime64(START, "us")}
    t_gps = np.arange(0.5, 9.0, 0.1)  # 10 Hz from 0.5 s to 8.9 s
    slow = {"wf_increment": 0.1, "wf_start_offset": 0.5, "wf_start_time": np.datetime64(START, "us")}
    vertical_mm = 2.0 * t_gps  # linear: interpolation is exact
    _tdms(run / "p.tdms", {"DAQ": [ChannelObject("DAQ", "roll", ROLL, properties=fast),
                                   ChannelObject("DAQ", "lateral", LAT, properties=fast)],
                           "GPS": [ChannelObject("GPS", "height", vertical_mm, properties=slow)]})
    channels = {**CHANNELS, "vertical": {"column": "height", "unit": "mm", "group": "GPS"}}
    outcome, tables = ingest(write_run(run, _posture("tdms", "p.tdms", channels, group="DAQ")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    cols, meta = _check(tables)
    inside = (T >= 0.5) & (T <= t_gps[-1] + 1e-9)
    np.testing.assert_allclose(cols["vertical_m"][inside], 2e-3 * T[inside], rtol=0, atol=1e-12)
    assert np.isnan(cols["vertical_m"][~inside]).all()
    assert meta["resampled"]["height"]["group"] == "GPS"
    assert meta["resampled"]["height"]["rate_hz"] == pytest.approx(10.0)
    assert any("interpolated" in w for w in outcome.warnings)


def test_tdms_channels_all_in_a_group_other_than_the_sources_take_their_own_timing(tmp_path):
    """The source names one group and its channels, each with `group`, another. Before: the first channel was
    looked for in the source's group, and the error told to set the group that was set."""
    from nptdms import ChannelObject

    run = tmp_path / "R"
    run.mkdir()
    fast = {"wf_increment": 1 / 260, "wf_start_offset": 0.0, "wf_start_time": np.datetime64(START, "us")}
    slow = {"wf_increment": 0.1, "wf_start_offset": 0.0, "wf_start_time": np.datetime64(START, "us")}
    _tdms(run / "p.tdms", {"Radsatz": [ChannelObject("Radsatz", "P_li", np.full(50, 60.0), properties=slow)],
                           "Kamera": [ChannelObject("Kamera", "roll", ROLL, properties=fast),
                                      ChannelObject("Kamera", "lateral", LAT, properties=fast)]})
    channels = {k: {**v, "group": "Kamera"} for k, v in CHANNELS.items()}
    outcome, tables = ingest(write_run(run, _posture("tdms", "p.tdms", channels, group="Radsatz")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)
    assert tables["posture"][1]["resampled"] == {}


def test_tdms_string_channel_is_an_ingest_error_not_a_crash(tmp_path):
    from nptdms import ChannelObject

    run = tmp_path / "R"
    run.mkdir()
    props = {"wf_increment": 1 / 260}
    _tdms(run / "p.tdms", {"g": [ChannelObject("g", "roll", np.array(["a"] * T.size), properties=props),
                                 ChannelObject("g", "lateral", LAT, properties=props)]})
    outcome, _ = ingest(write_run(run, _posture("tdms", "p.tdms")), tmp_path / "out")
    message = error_of(outcome)
    assert "p.tdms" in message and "internal error" not in message


def test_nptdms_big_endian_labview_file_values():
    path = nptdms_data("big_endian.tdms")
    spec = SourceSpec(format="tdms", file=path.name, group="Measured Data",
                      channels={"roll": {"column": "Phase sweep", "unit": "deg"}})
    raw = read_binary(path, spec)
    # npTDMS's own expected values for this LabVIEW file
    np.testing.assert_allclose(raw.columns["Phase sweep"][:10], [0.0, 0.0634176, 0.1265799, 0.1892325, 0.2511234,
                                                                 0.3120033, 0.3716271, 0.4297548, 0.4861524,
                                                                 0.5405928], atol=1e-7)
    assert raw.time.size == 3500 and raw.time[1] == pytest.approx(0.001)
    # NI_ExpIsRelativeTime: the 1904 epoch is no wall-clock time; DAQmx's experiment start stamp is (UTC)
    assert raw.start == dt.datetime(2018, 11, 13, 23, 4, 49, 854590, tzinfo=dt.UTC)
    assert raw.units == {"Phase sweep": ""}


def test_nptdms_raw_timestamps_file_start_and_rate():
    path = nptdms_data("raw_timestamps.tdms")
    raw = read_binary(path, SourceSpec(format="tdms", file=path.name,
                                       channels={"roll": {"column": "Untitled", "unit": "deg"}}))
    assert raw.start == dt.datetime(2024, 1, 24, 1, 48, 43, 68614, tzinfo=dt.UTC)
    assert raw.time.size == 128
    np.testing.assert_allclose(np.diff(raw.time), 0.001)


def test_nptdms_daqmx_raw_file_is_scaled_and_declares_volts():
    from fieldtest.io.units import resolve_unit

    path = nptdms_data("raw1.tdms")
    spec = SourceSpec(format="tdms", file=path.name, channels={"sync": {"column": "First  Channel"}})
    raw = read_binary(path, spec)
    # npTDMS's own expected values: DAQmx raw counts through the file's linear scale
    np.testing.assert_allclose(raw.columns["First  Channel"][:5],
                               [-0.18402661, 0.14801477, -0.24506363, -0.29725028, -0.20020142], atol=1e-8)
    assert raw.time.size == 2000 and 1 / raw.time[1] == pytest.approx(50_000)
    assert raw.start == dt.datetime(2016, 12, 15, 22, 35, 21, tzinfo=dt.UTC)
    assert resolve_unit("sync", None, raw.units["First  Channel"], scaled=False, key="k") == ("V", None)


def test_nptdms_signalexpress_file_without_a_start_offset():
    # SignalExpress writes wf_increment and wf_start_time but no wf_start_offset
    path = nptdms_data("Digital_Input.tdms")
    channel = {"sync": {"column": "Dev1_port3_line7 - line 0", "unit": "V"}}
    with pytest.raises(IngestError, match=r"has 3 channel groups; set 'group' in run.toml to one of "
                                          r"'07/09/2012 06:58:23 PM - Digital Input - All Data'"):
        read_binary(path, SourceSpec(format="tdms", file=path.name, channels=channel))
    spec = SourceSpec(format="tdms", file=path.name, group="07/09/2012 06:58:23 PM - Digital Input - All Data",
                      channels=channel)
    raw = read_binary(path, spec)
    np.testing.assert_array_equal(raw.columns["Dev1_port3_line7 - line 0"][:10], [0, 1] * 5)
    assert raw.time.size == 20000 and raw.time[0] == 0.0 and raw.time[-1] == pytest.approx(19999 * 0.0005)
    assert raw.start == dt.datetime(2012, 7, 9, 23, 58, 24, 593732, tzinfo=dt.UTC)


# --- MDF4 ----------------------------------------------------------------------------


def _mdf(path: Path, groups: list[tuple[str, list]], start=UTC_START) -> None:
    from asammdf import MDF, Signal

    mdf = MDF(version="4.10")
    mdf.header.start_time = start
    for name, signals in groups:
        mdf.append([Signal(*s[:2], name=s[2], unit=s[3]) for s in signals], comment=name, acq_name=name)
    mdf.save(path, overwrite=True)
    mdf.close()


def test_mdf4_multi_rate_logger_with_a_name_in_two_groups(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    t10 = np.arange(0.0, 9.05, 0.1)
    _mdf(run / "p.mf4", [("CAN", [(ROLL, T, "roll", "deg"), (LAT, T, "lateral", "m"),
                                  (np.full(T.size, 7.0), T, "height", "mm")]),
                         ("GPS", [(3.0 * t10, t10, "height", "mm")])],
         start=START.replace(tzinfo=dt.timezone(dt.timedelta(hours=2))))
    channels = {**CHANNELS, "vertical": {"column": "height", "unit": "mm"}}
    outcome, _ = ingest(write_run(run, _posture("mdf4", "p.mf4", channels)), tmp_path / "out")
    message = error_of(outcome)
    assert "is found in 2 channel groups (0 'CAN', 1 'GPS')" in message and "Set group" in message

    channels["vertical"]["group"] = "GPS"
    outcome, tables = ingest(write_run(run, _posture("mdf4", "p.mf4", channels)), tmp_path / "out2")
    assert outcome.ok, outcome.errors
    cols, meta = _check(tables, start=UTC_START - dt.timedelta(hours=2))  # the header's zone is kept
    inside = T <= t10[-1] + 1e-9
    np.testing.assert_allclose(cols["vertical_m"][inside], 3e-3 * T[inside], rtol=0, atol=1e-12)
    assert np.isnan(cols["vertical_m"][~inside]).all()
    assert meta["resampled"]["height"]["rate_hz"] == pytest.approx(10.0)


def test_mdf4_declared_rad_against_run_toml_deg_fails(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    _mdf(run / "p.mf4", [("CAN", [(np.deg2rad(ROLL), T, "roll", "rad"), (LAT, T, "lateral", "m")])])
    outcome, _ = ingest(write_run(run, _posture("mdf4", "p.mf4")), tmp_path / "out")
    assert "declares roll in 'rad' but run.toml says unit = 'deg'" in error_of(outcome)
    # without a unit in run.toml, the file's own unit is used
    outcome, tables = ingest(write_run(run, _posture("mdf4", "p.mf4", {"roll": {"column": "roll"},
                                                                      "lateral": {"column": "lateral"}})),
                             tmp_path / "out2")
    assert outcome.ok, outcome.errors
    _check(tables)


def _unfinalize(path: Path) -> None:
    """Set the identification block's unfinalized flags (bytes 60-61), as a logger that lost power leaves them."""
    with path.open("r+b") as f:
        f.seek(60)
        f.write((1).to_bytes(2, "little"))


def test_an_unfinalized_mdf4_is_read_from_a_copy_that_is_never_left_behind(tmp_path, monkeypatch):
    import contextlib
    import os
    import shutil
    import tempfile

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # the temporary folder of the process
    run = tmp_path / "R"
    run.mkdir()
    _mdf(run / "p.mf4", [("CAN", [(ROLL, T, "roll", "deg"), (LAT, T, "lateral", "m")])])
    _unfinalize(run / "p.mf4")
    raw = (run / "p.mf4").read_bytes()
    outcome, tables = ingest(write_run(run, _posture("mdf4", "p.mf4")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)
    assert (run / "p.mf4").read_bytes() == raw  # asammdf finalized its copy, not the file
    assert list(scratch.iterdir()) == []

    (run / "p.mf4").write_bytes(raw[:64] + bytes(range(256)) * 2)  # unfinalized, and broken after its first block
    open_when_removed = []
    rmtree = shutil.rmtree

    def spy(path, *args, **kwargs):  # what the process still has open in the folder as it is removed
        fds = Path("/proc/self/fd")
        for fd in fds.iterdir() if fds.is_dir() else ():
            with contextlib.suppress(OSError):
                if os.readlink(fd).startswith(str(path)):
                    open_when_removed.append(os.readlink(fd))
        return rmtree(path, *args, **kwargs)

    monkeypatch.setattr(shutil, "rmtree", spy)
    outcome, _ = ingest(write_run(run, _posture("mdf4", "p.mf4")), tmp_path / "out2")
    assert "is not a readable MDF4 file" in error_of(outcome)
    assert list(scratch.iterdir()) == []  # before: asammdf kept its copy of a file it could not read
    # the half-made MDF's own temporary file is closed first: removed while open, its finalizer
    # failed later to remove it again, and Python printed 'Exception ignored in ...'
    assert open_when_removed == []


def test_a_run_killed_while_asammdf_reads_its_copy_leaves_the_copy_for_its_next_run_to_remove(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    run = tmp_path / "R"
    run.mkdir()
    _mdf(run / "p.mf4", [("CAN", [(ROLL, T, "roll", "deg"), (LAT, T, "lateral", "m")])])
    _unfinalize(run / "p.mf4")
    raw = (run / "p.mf4").read_bytes()
    write_run(run, _posture("mdf4", "p.mf4"))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    # SIGKILL (no clean-up runs) once asammdf has made its finalized copy and is reading it
    child = ("import os, signal, sys, asammdf\n"
             "from pathlib import Path\n"
             "real = asammdf.MDF\n"
             "def killed(*args, **kwargs):\n"
             "    real(*args, **kwargs)\n"
             "    os.kill(os.getpid(), signal.SIGKILL)\n"
             "asammdf.MDF = killed\n"
             "from fieldtest.runner.run import process_run\n"
             "process_run(Path(sys.argv[1]), Path(sys.argv[2]), stages=('ingest',))\n")
    done = subprocess.run([sys.executable, "-c", child, str(run), str(tmp_path / "out")],
                          env={**os.environ, "TMPDIR": str(tmp)}, capture_output=True, timeout=300)
    assert done.returncode == -signal.SIGKILL, done.stderr.decode()
    assert list(tmp.iterdir()) == []  # before: the copy stayed in the system's temporary folder
    left = list((tmp_path / "out" / "R" / "ingest").glob(".posture.parquet.*.tmp"))
    assert len(left) == 1 and any(p.is_file() for p in left[0].iterdir())  # the copy, beside the target
    assert (run / "p.mf4").read_bytes() == raw
    outcome, tables = ingest(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)
    assert list((tmp_path / "out" / "R" / "ingest").glob(".*")) == []


def test_int16_raw_counts_fail_until_scaled(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    run = tmp_path / "R"
    run.mkdir()
    counts = np.round(ROLL * 1000).astype(np.int16)  # 1 count = 1 mdeg
    pq.write_table(pa.table({"t": T, "roll": counts, "lateral": LAT}), run / "p.parquet")
    outcome, _ = ingest(write_run(run, _posture("parquet", "p.parquet", time="t")), tmp_path / "out")
    message = error_of(outcome)
    assert "roll reaches 1500 in internal units" in message and "int16 integers: raw counts?" in message
    assert "Set scale and offset in [sources.posture.channels.roll]" in message

    channels = {**CHANNELS, "roll": {"column": "roll", "unit": "deg", "scale": 0.001}}
    outcome, tables = ingest(write_run(run, _posture("parquet", "p.parquet", channels, time="t")), tmp_path / "o2")
    assert outcome.ok, outcome.errors
    np.testing.assert_allclose(tables["posture"][0]["roll_deg"], counts * 0.001, rtol=0, atol=1e-12)


def test_plausibility_warn_keeps_the_old_behaviour(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from fieldtest.runner.run import process_run
    from fieldtest.stages.params import IngestParams, Params

    run = tmp_path / "R"
    run.mkdir()
    pq.write_table(pa.table({"t": T, "roll": ROLL * 1000, "lateral": LAT}), run / "p.parquet")
    write_run(run, _posture("parquet", "p.parquet", time="t"))
    outcome = process_run(run, tmp_path / "out", stages=("ingest",),
                          params=Params(ingest=IngestParams(plausibility="warn")))
    assert outcome.ok and any("implausible" in w for w in outcome.warnings)


# --- Parquet -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["timestamp-utc", "timestamp-naive", "int64-us"])
def test_parquet_absolute_time_columns(tmp_path, kind):
    import pyarrow as pa
    import pyarrow.parquet as pq

    run = tmp_path / "R"
    run.mkdir()
    us = np.datetime64(START, "us") + (T * 1e6).round().astype("timedelta64[us]")
    time = {"timestamp-utc": pa.array(us, pa.timestamp("us", tz="UTC")),
            "timestamp-naive": pa.array(us.astype("datetime64[ns]"), pa.timestamp("ns")),
            "int64-us": pa.array(us.astype(np.int64))}[kind]
    pq.write_table(pa.table({"t": time, "roll": ROLL, "lateral": LAT}), run / "p.parquet")
    keys = {"time_unit": "us"} if kind == "int64-us" else {}
    outcome, tables = ingest(write_run(run, _posture("parquet", "p.parquet", time="t", **keys)), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)  # naive stamps are UTC by default


def test_parquet_float32_time_too_coarse_is_refused(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    run = tmp_path / "R"
    run.mkdir()
    t = (30_000.0 + T).astype(np.float32)  # 8 h into a log: float32 steps of 2 ms against 3.8 ms samples
    pq.write_table(pa.table({"t": t, "roll": ROLL, "lateral": LAT}), run / "p.parquet")
    outcome, _ = ingest(write_run(run, _posture("parquet", "p.parquet", time="t")), tmp_path / "out")
    message = error_of(outcome)
    assert "time is stored as float32" in message and "cannot be told apart" in message
