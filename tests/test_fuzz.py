"""Fuzzing: no CSV content and no run.toml text may crash with anything but a fieldtest error."""

from __future__ import annotations

import string

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fieldtest.errors import ConfigError, FieldtestError
from synth import csv_to_table

from fieldtest.io.runconfig import SourceSpec, parse_run_config


def read_source(path, spec, source):
    """Stream a CSV into Parquet, as ingest does, and read it back."""
    return csv_to_table(path, spec, [("roll_deg", "roll_deg", 1.0, 0.0), ("lat", "lateral_m", 0.001, 0.0)])


SPEC = SourceSpec(format="csv", file="x.csv", time="time_s",
                  channels={"roll": {"column": "roll_deg", "unit": "deg"}, "lateral": {"column": "lat", "unit": "mm"}})
EU = SPEC.model_copy(update={"delimiter": ";", "decimal": ",", "skip_rows": 1})

cells = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(string.printable, max_size=6),
                  st.sampled_from(["", "NaN", "1e400", "-", "1,5", "0x10", " 3 "]))
rows = st.lists(st.lists(cells, min_size=0, max_size=5), max_size=30)
headers = st.sampled_from(["time_s,roll_deg,lat", "time_s,roll_deg", "roll_deg,lat,time_s", "", "a,b,c",
                           "time_s;roll_deg;lat", "\ufefftime_s,roll_deg,lat"])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(header=headers, body=rows, sep=st.sampled_from([",", ";"]), tail=st.sampled_from(["", "\n", "\r\n", "\n\n"]))
def test_csv_reader_never_crashes(tmp_path, header, body, sep, tail):
    path = tmp_path / "x.csv"
    path.write_text(header + "\n" + "\n".join(sep.join(r) for r in body) + tail, encoding="utf-8")
    for spec in (SPEC, EU):
        try:
            cols = read_source(path, spec, source="posture")
        except FieldtestError:
            continue
        assert cols["time_s"].shape == cols["roll_deg"].shape


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400))
def test_csv_reader_survives_bytes(tmp_path, data):
    path = tmp_path / "x.csv"
    path.write_bytes(data)
    try:
        read_source(path, SPEC, source="posture")
    except FieldtestError:
        pass


toml_values = st.one_of(st.integers(), st.floats(allow_nan=False), st.booleans(), st.text(max_size=10).map(repr),
                        st.just("[1, 2]"), st.just("2016-05-12T14:03:11"), st.just("{ column = 'a', unit = 'mm' }"))
keys = st.sampled_from(["run_id", "vehicle", "leeward_side", "train_speed_kmh", "description", "extra", "format",
                        "file", "time", "start", "delimiter", "decimal", "skip_rows", "encoding", "group", "roll",
                        "lateral", "P_left", "unit", "column"])
tables = st.sampled_from(["", "[sources.posture]", "[sources.wheelset]", "[sources.posture.channels]",
                          "[sources.wheelset.channels]", "[sources.wind]", "[sources]"])


@settings(max_examples=300, deadline=None)
@given(lines=st.lists(st.one_of(st.tuples(keys, toml_values).map(lambda kv: f"{kv[0]} = {kv[1]}"), tables,
                                st.text(max_size=20)), max_size=25))
def test_run_toml_parser_never_crashes(lines):
    try:
        parse_run_config("\n".join(lines))
    except ConfigError:
        pass


@pytest.fixture(scope="module")
def binary_runs(tmp_path_factory):
    from synth import write_simple_run

    root = tmp_path_factory.mktemp("binary")
    return {fmt: write_simple_run(root / fmt, fmt, duration_s=2.0) for fmt in ("parquet", "tdms", "mdf4")}


@pytest.mark.parametrize("fmt", ["parquet", "tdms", "mdf4"])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_damaged_binary_files_give_ingest_errors_only(tmp_path, binary_runs, fmt, data):
    from synth import read_binary

    from fieldtest.io.runconfig import load_run_config

    run = binary_runs[fmt]
    spec = load_run_config(run).sources["posture"]
    original = (run / spec.file).read_bytes()
    cut = data.draw(st.integers(8, len(original)), label="cut")
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(original) - 1), st.integers(1, 255)), max_size=6))
    damaged = bytearray(original[:cut])
    for at, xor in flips:
        if at < len(damaged):
            damaged[at] ^= xor
    path = tmp_path / spec.file
    path.write_bytes(bytes(damaged))
    try:
        read_binary(path, spec)
    except FieldtestError:
        pass


def test_a_first_time_of_infinity_is_an_ingest_error(tmp_path):
    # found by the fuzzer: '1E400' parses as inf, which once reached the epoch conversion
    # (-inf and NaN are no epoch; ingest's time check refuses them)
    path = tmp_path / "x.csv"
    for cell in ("1E400", "inf"):
        path.write_text(f"time_s,roll_deg,lat\n{cell},1,2\n0,1,2\n")
        try:
            read_source(path, SPEC, source="posture")
        except FieldtestError as exc:
            assert "time" in str(exc)
        else:
            raise AssertionError(f"{cell} was accepted as a time")
