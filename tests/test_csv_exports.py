"""CSV and text exports as DAQ software writes them: each read to the right numbers, or refused with the fix."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest
from daq import START, error_of, ingest, posture_signals, write_run

T, ROLL, LAT = posture_signals()


def _rows(sep=",", decimal=".", time=None, lateral_scale=1000.0, fmt="{:.9f}"):
    times = [fmt.format(x) for x in T] if time is None else time
    out = []
    for i, t in enumerate(times):
        cells = [t, fmt.format(ROLL[i]), fmt.format(LAT[i] * lateral_scale)]
        out.append(sep.join(c.replace(".", ",") if decimal == "," and j else c for j, c in enumerate(cells)))
    return out


def _posture(file="posture.csv", **keys):
    channels = keys.pop("channels", {"roll": {"column": "roll_deg", "unit": "deg"},
                                     "lateral": {"column": "lateral_mm", "unit": "mm"}})
    return {"posture": {"format": "csv", "file": file, "time": keys.pop("time", "time_s"), **keys,
                        "channels": channels}}


def _check(tables, *, start=None, time=T):
    cols, meta = tables["posture"]
    assert cols["time_s"].size == T.size
    np.testing.assert_allclose(cols["time_s"], time, rtol=0, atol=1e-6)
    np.testing.assert_allclose(cols["roll_deg"], ROLL, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cols["lateral_m"], LAT, rtol=0, atol=1e-9)
    if start is not None:
        assert dt.datetime.fromisoformat(meta["start"]) == start
    return meta


def test_skip_rows_counts_comment_lines_too(tmp_path):
    # the data contract's case: '#' metadata lines before the header, skip_rows = their number
    run = tmp_path / "R"
    run.mkdir()
    lines = ["# Messung R01", "# Datum 2016-05-12", "time_s,roll_deg,lateral_mm", *_rows()]
    lines.insert(100, "# pause")  # a comment line inside the data is still dropped
    (run / "posture.csv").write_text("\n".join(lines) + "\n")
    outcome, tables = ingest(write_run(run, _posture(skip_rows=2)), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)


@pytest.mark.parametrize("where", ["nowhere", "a metadata line", "a data line"])
def test_the_comment_character_is_looked_for_only_in_a_file_that_holds_it(tmp_path, monkeypatch, where):
    """polars checks every line for the comment character, which slows its parse: a file that
    holds the character nowhere is parsed without that check, with the same numbers."""
    import polars as pl

    seen, scan = [], pl.scan_csv
    monkeypatch.setattr(pl, "scan_csv", lambda *a, **kw: seen.append(kw.get("comment_prefix")) or scan(*a, **kw))
    run = tmp_path / "R"
    run.mkdir()
    meta = "# Messung R01" if where == "a metadata line" else "Messung R01"
    lines = [meta, "time_s,roll_deg,lateral_mm", *_rows()]
    if where == "a data line":
        lines.insert(100, "# pause")  # dropped as the comment it is
    (run / "posture.csv").write_text("\n".join(lines) + "\n")
    outcome, tables = ingest(write_run(run, _posture(skip_rows=1)), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)
    assert seen and set(seen) == ({None} if where == "nowhere" else {"#"})


def test_catman_style_units_row_gives_the_units(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    head = ["catman Export", "Datei: R01.bin", "Zeit  \tRollwinkel\tQuerversatz", "s\t°\tmm"]
    (run / "posture.txt").write_text("\n".join(head + _rows("\t")) + "\n\n\n", encoding="utf-8")
    sources = _posture("posture.txt", time="Zeit", delimiter="\t", skip_rows=2, units_row=True,
                       channels={"roll": {"column": "Rollwinkel"}, "lateral": {"column": "Querversatz"}})
    outcome, tables = ingest(write_run(run, sources), tmp_path / "out")
    assert outcome.ok, outcome.errors
    meta = _check(tables)
    assert meta["logged_units"] == {"roll": "°", "lateral": "mm"}
    assert meta["declared_units"] == {"roll": "°", "lateral": "mm"}


@pytest.mark.parametrize("meta_lines", [2, 1023, 1300])  # the first rows inside, across, beyond the 64 KB head
def test_the_layout_is_read_wherever_the_first_rows_lie(tmp_path, meta_lines):
    run = tmp_path / "R"
    run.mkdir()
    meta = [f"# Kanal {i:05d} " + "x" * 49 for i in range(meta_lines)]  # 64 bytes a line with its newline
    head = ["Zeit  \tRollwinkel\tQuerversatz", "s\t°\tmm"]
    (run / "posture.txt").write_text("\n".join(meta + head + _rows("\t")) + "\n", encoding="utf-8")
    if meta_lines == 1023:  # the header and the units row end in the head, the first data row does not
        text = (run / "posture.txt").read_bytes()
        units_end = text.index(b"\n", text.index(b"\n", text.index(b"Zeit")) + 1)
        assert units_end < 65536 < text.index(b"\n", units_end + 1)
    sources = _posture("posture.txt", time="Zeit", delimiter="\t", skip_rows=meta_lines, units_row=True,
                       channels={"roll": {"column": "Rollwinkel"}, "lateral": {"column": "Querversatz"}})
    outcome, tables = ingest(write_run(run, sources), tmp_path / "out")
    assert outcome.ok, outcome.errors
    meta_out = _check(tables)
    assert meta_out["logged_units"] == {"roll": "°", "lateral": "mm"}


def test_units_row_that_disagrees_with_run_toml_fails_naming_both(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", "s,rad,mm", *_rows()]) + "\n")
    outcome, _ = ingest(write_run(run, _posture(units_row=True)), tmp_path / "out")
    message = error_of(outcome)
    assert "declares roll in 'rad' but run.toml says unit = 'deg'" in message
    assert "[sources.posture.channels.roll]" in message


def test_dewesoft_style_decimal_commas_cp1252_and_bracketed_units(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    head = ["Dewesoft X3 export;R01", "Start;12.05.2016 14:03:11", "Time;Roll;Lateral", "[s];[°];[mm]"]
    (run / "posture.csv").write_bytes(("\r\n".join(head + _rows(";", ",")) + "\r\n").encode("cp1252"))
    sources = _posture(time="Time", delimiter=";", decimal=",", skip_rows=2, units_row=True, encoding="cp1252",
                       channels={"roll": {"column": "Roll"}, "lateral": {"column": "Lateral", "unit": "mm"}})
    outcome, tables = ingest(write_run(run, sources), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)


def test_diadem_style_utf16_with_spaces_around_names(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    head = ["  time_s \t roll_deg \t lateral_mm "]
    (run / "posture.txt").write_bytes(("\r\n".join(head + _rows("\t")) + "\r\n\r\n").encode("utf-16"))
    outcome, tables = ingest(write_run(run, _posture("posture.txt", delimiter="\t")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)


def test_iso_time_column_with_a_timezone_key(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    local = [(START + dt.timedelta(seconds=float(x))).isoformat(timespec="microseconds") for x in T]
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", *_rows(time=local)]) + "\n")
    outcome, tables = ingest(write_run(run, _posture(timezone="Europe/Berlin")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    # May is summer time in Berlin: UTC+2
    _check(tables, start=START.replace(tzinfo=dt.UTC) - dt.timedelta(hours=2))


def test_iso_time_with_an_offset_keeps_its_zone(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    zone = dt.timezone(dt.timedelta(hours=-5))
    stamps = [(START.replace(tzinfo=zone) + dt.timedelta(seconds=float(x))).isoformat() for x in T]
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", *_rows(time=stamps)]) + "\n")
    outcome, tables = ingest(write_run(run, _posture(timezone="Europe/Berlin")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables, start=START.replace(tzinfo=dt.UTC) + dt.timedelta(hours=5))


def test_time_format_for_a_european_date_column(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    stamps = [(START + dt.timedelta(seconds=float(x))).strftime("%d.%m.%Y %H:%M:%S.%f") for x in T]
    (run / "posture.csv").write_text("\n".join(["time_s;roll_deg;lateral_mm", *_rows(";", time=stamps)]) + "\n")
    sources = _posture(delimiter=";", time_format="%d.%m.%Y %H:%M:%S.%f")
    outcome, tables = ingest(write_run(run, sources), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables, start=START.replace(tzinfo=dt.UTC))


@pytest.mark.parametrize(("unit", "per_s"), [("us", 10**6), ("ns", 10**9), ("ms", 10**3)])
def test_integer_epoch_time_column(tmp_path, unit, per_s):
    run = tmp_path / "R"
    run.mkdir()
    epoch0 = int((START.replace(tzinfo=dt.UTC) - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)).total_seconds() * per_s)
    ints = [str(epoch0 + int(round(x * per_s))) for x in T]
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", *_rows(time=ints)]) + "\n")
    outcome, tables = ingest(write_run(run, _posture(time_unit=unit)), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables, start=START.replace(tzinfo=dt.UTC), time=np.round(T * per_s) / per_s)


def test_relative_millisecond_counter(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    ms = [f"{x * 1000:.6f}" for x in T]
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", *_rows(time=ms)]) + "\n")
    outcome, tables = ingest(write_run(run, _posture(time_unit="ms")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    assert tables["posture"][1]["start"] is None
    _check(tables)


# --- messages that name the fix ------------------------------------------------------


def _fails(tmp_path, text: str | bytes, **keys) -> str:
    run = tmp_path / "R"
    run.mkdir(exist_ok=True)
    data = text.encode() if isinstance(text, str) else text
    (run / keys.get("file", "posture.csv")).write_bytes(data)
    outcome, _ = ingest(write_run(run, _posture(**keys)), tmp_path / "out")
    message = error_of(outcome)
    assert "np.float" not in message and "\n" not in message
    assert "posture.csv" in message
    return message


def test_message_wrong_delimiter(tmp_path):
    text = "\n".join(["time_s;roll_deg;lateral_mm", *_rows(";")]) + "\n"
    assert "Set delimiter = ';'" in _fails(tmp_path, text)


def test_message_decimal_commas(tmp_path):
    text = "\n".join(["time_s;roll_deg;lateral_mm", *_rows(";", ",")]) + "\n"
    message = _fails(tmp_path, text, delimiter=";")
    assert "Set decimal = ','" in message and "column 'roll_deg'" in message


def test_message_decimal_comma_in_the_time_column(tmp_path):
    text = "\n".join(["time_s;roll_deg;lateral_mm", *(r.replace(".", ",") for r in _rows(";"))]) + "\n"
    assert "Set decimal = ','" in _fails(tmp_path, text, delimiter=";")


def test_message_replacement_characters_in_a_name(tmp_path):
    text = "\n".join(["time_s,roll_deg,lateral_mm,Temp_°C", *(r + ",20" for r in _rows())]) + "\n"
    message = _fails(tmp_path, text.encode("latin-1"))
    assert "Set encoding, for example 'latin-1'" in message


def test_message_time_in_ms_read_as_seconds(tmp_path):
    ms = [f"{x * 1000:.6f}" for x in T]
    text = "\n".join(["time_s,roll_deg,lateral_mm", *_rows(time=ms)]) + "\n"
    message = _fails(tmp_path, text)
    assert "1000× below the nominal 260 Hz" in message and "Set time_unit = 'ms'" in message


def test_message_data_row_read_as_header(tmp_path):
    text = "\n".join(["# R01", "time_s,roll_deg,lateral_mm", *_rows()]) + "\n"
    message = _fails(tmp_path, text, skip_rows=2)
    assert "a data row where the header should be" in message and "Set skip_rows" in message


def test_message_header_line_with_the_comment_character(tmp_path):
    text = "\n".join(["#time_s,roll_deg,lateral_mm", *_rows()]) + "\n"
    message = _fails(tmp_path, text)
    assert "starts with the comment character '#'" in message and 'Set comment = ""' in message


def test_comment_off_reads_a_header_that_starts_with_hash(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / "posture.csv").write_text("\n".join(["#time_s,roll_deg,lateral_mm", *_rows()]) + "\n")
    outcome, tables = ingest(write_run(run, _posture(time="#time_s", comment="")), tmp_path / "out")
    assert outcome.ok, outcome.errors
    _check(tables)


def test_message_skip_rows_off_by_some_lines(tmp_path):
    text = "\n".join(["Export", "Channel list", "Comment", "time_s,roll_deg,lateral_mm", *_rows()]) + "\n"
    message = _fails(tmp_path, text, skip_rows=1)
    assert "Set skip_rows = 3" in message


def test_message_acceleration_in_g(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", *_rows()]) + "\n")
    (run / "wheelset.csv").write_text("\n".join(["time_s,P_left,P_right,ay",
                                                 *(f"{x:.6f},70,70,0.01" for x in T)]) + "\n")
    sources = {**_posture(), "wheelset": {"format": "csv", "file": "wheelset.csv", "time": "time_s", "channels": {
        "P_left": {"column": "P_left", "unit": "kN"}, "P_right": {"column": "P_right", "unit": "kN"},
        "ay_bogie": {"column": "ay", "unit": "g"}}}}
    outcome, _ = ingest(write_run(run, sources), tmp_path / "out")
    assert "write 'g0'" in error_of(outcome)


def test_message_unknown_signal_lists_the_valid_names(tmp_path):
    import tomli_w

    from fieldtest.core.signals import signals_for
    from fieldtest.errors import ConfigError
    from fieldtest.io.runconfig import parse_run_config

    sources = _posture(channels={"roll": {"column": "r", "unit": "deg"}, "lateral": {"column": "l", "unit": "m"},
                                 "heave": {"column": "h", "unit": "m"}})
    with pytest.raises(ConfigError, match=r"'heave', which is not a posture signal\.") as info:
        parse_run_config(tomli_w.dumps({"leeward_side": "right", "sources": sources}))
    for name in signals_for("posture"):
        assert repr(name) in str(info.value)


def test_stderr_holds_fieldtest_lines_only_without_verbose(tmp_path):
    # a damaged TDMS file makes npTDMS log warnings and asammdf's finalizer fail on a damaged MDF4 file
    import subprocess
    import sys

    from synth import write_simple_run

    raw = tmp_path / "raw"
    (write_simple_run(raw / "T", "tdms", duration_s=2.0) / "posture.tdms").write_bytes(b"TDSm" + bytes(200))
    (write_simple_run(raw / "M", "mdf4", duration_s=2.0) / "posture.mf4").write_bytes(b"MDF     4.10    " + bytes(300))
    done = subprocess.run([sys.executable, "-m", "fieldtest.cli", "run", str(raw), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True)
    assert done.returncode == 1
    assert "FAILED" in done.stdout
    assert done.stderr.strip() == "", done.stderr


def test_a_units_row_in_grad_is_not_read_as_gradians(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / "posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_mm", "s,Grad,mm", *_rows()]) + "\n")
    channels = {"roll": {"column": "roll_deg"}, "lateral": {"column": "lateral_mm"}}
    outcome, _ = ingest(write_run(run, _posture(units_row=True, channels=channels)), tmp_path / "out")
    assert "German exports use for degrees and pint reads as gradians" in error_of(outcome)
    channels["roll"]["unit"] = "deg"
    outcome, tables = ingest(write_run(run, _posture(units_row=True, channels=channels)), tmp_path / "out2")
    assert outcome.ok, outcome.errors
    _check(tables)
