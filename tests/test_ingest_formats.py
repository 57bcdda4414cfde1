"""Every raw format gives the same canonical SI signals as the equivalent CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from daq import nptdms_data
from synth import P_STATIC_N, csv_to_table, read_binary, write_simple_run

from fieldtest.io.runconfig import SourceSpec, load_run_config
from fieldtest.io.tables import read_table
from fieldtest.runner.run import process_run

FORMATS = ["csv", "csv-eu", "parquet", "tdms", "mdf4"]


def _ingest(tmp_path: Path, fmt: str) -> dict[str, dict[str, np.ndarray]]:
    run = write_simple_run(tmp_path / "raw" / f"R_{fmt}", fmt, duration_s=5.0)
    outcome = process_run(run, tmp_path / "out", stages=("ingest",))
    assert outcome.ok, outcome.errors
    store = tmp_path / "out" / run.name / "ingest"
    return {src: read_table(store / f"{src}.parquet")[0] for src in ("wheelset", "posture")}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return _ingest(tmp_path_factory.mktemp("ref"), "csv")


@pytest.mark.parametrize("fmt", FORMATS[1:])
def test_format_matches_csv(tmp_path, fmt, reference):
    got = _ingest(tmp_path, fmt)
    for source, columns in reference.items():
        assert set(got[source]) == set(columns)
        for name, values in columns.items():
            # CSV holds 9 decimals of the logged unit (kN, deg, mm); the binary formats full float64
            atol = {"P_left_N": 1e-6, "P_right_N": 1e-6, "lateral_m": 1e-12}.get(name, 1e-9)
            np.testing.assert_allclose(got[source][name], values, rtol=0, atol=atol, err_msg=f"{source}.{name}")


def test_units_are_converted_to_si(reference):
    wheelset, posture = reference["wheelset"], reference["posture"]
    assert set(wheelset) == {"time_s", "P_left_N", "P_right_N"}
    assert set(posture) == {"time_s", "roll_deg", "lateral_m"}
    # written in kN and mm; internally N and m
    total = wheelset["P_left_N"] + wheelset["P_right_N"]
    np.testing.assert_allclose(total, 2 * P_STATIC_N, rtol=1e-8)
    assert 0.02 < np.abs(posture["lateral_m"]).max() < 0.04


def test_european_csv_has_its_dialect(tmp_path):
    run = write_simple_run(tmp_path / "R_eu", "csv-eu", duration_s=1.0)
    lines = (run / "posture.csv").read_text().splitlines()
    assert lines[0].startswith("Messung;") and lines[1].startswith("Erstellt;")
    assert lines[2] == "time_s;roll_deg;lateral_mm"
    assert "," in lines[4] and "." not in lines[4]
    config = load_run_config(run)
    spec = config.sources["posture"]
    assert (spec.delimiter, spec.decimal, spec.skip_rows) == (";", ",", 2)


_stream = csv_to_table


def test_csv_with_bom_comments_and_latin1(tmp_path):
    text = "# logged by DAQ\ntime_s,Wank_°\n0.0,1.5\n# pause\n0.5,2.5\n"
    path = tmp_path / "posture.csv"
    path.write_bytes(text.encode("latin-1"))
    spec = SourceSpec(format="csv", file="posture.csv", time="time_s", encoding="latin-1",
                      channels={"roll": {"column": "Wank_°", "unit": "deg"}})
    cols = _stream(path, spec)
    np.testing.assert_array_equal(cols["time_s"], [0.0, 0.5])
    np.testing.assert_array_equal(cols["Wank_°"], [1.5, 2.5])
    path.write_bytes(b"\xef\xbb\xbf" + "time_s,roll\n0,1\n1,2\n".encode())
    spec = SourceSpec(format="csv", file="posture.csv", time="time_s", channels={"roll": {"column": "roll", "unit": "deg"}})
    np.testing.assert_array_equal(_stream(path, spec)["roll"], [1.0, 2.0])


def test_real_tdms_wrong_group_gets_a_hint():
    from fieldtest.errors import IngestError

    path = nptdms_data("big_endian.tdms")
    spec = SourceSpec(format="tdms", file=path.name, group="Measured",
                      channels={"roll": {"column": "Amplitude sweep", "unit": "deg"}})
    with pytest.raises(IngestError, match=r"no channel group 'Measured'\. Did you mean 'Measured Data'"):
        read_binary(path, spec)
