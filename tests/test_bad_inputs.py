"""Each bad input gives the documented error, naming the file and the channel."""

from __future__ import annotations

import pickle
import re

import pytest
from synth import write_simple_run

from fieldtest.errors import ConfigError, IngestError, UnitError
from fieldtest.io.runconfig import load_run_config
from fieldtest.runner.run import process_run
from fieldtest.stages.base import RunContext
from fieldtest.stages.ingest import check_source, write_source
from fieldtest.stages.params import IngestParams
from fieldtest.io.store import RunStore


@pytest.fixture
def run(tmp_path):
    return write_simple_run(tmp_path / "raw" / "R01", "csv", duration_s=2.0)


def _ingest(run, tmp_path, source="posture", *, in_memory=False):
    ctx = RunContext(run_dir=run, config=load_run_config(run), store=RunStore(tmp_path / "out", "R01"))
    return check_source(write_source(ctx, source, IngestParams(), in_memory=in_memory), IngestParams())


def _edit_toml(run, old, new):
    path = run / "run.toml"
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def test_missing_file(run, tmp_path):
    (run / "posture.csv").unlink()
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture': file not found\. Check 'file'"):
        _ingest(run, tmp_path)


def test_a_file_named_in_another_case_gets_the_name_it_has(run, tmp_path):
    """A campaign copied from Windows, whose run.toml says Posture.csv for posture.csv."""
    _edit_toml(run, 'file = "posture.csv"', 'file = "Posture.csv"')
    with pytest.raises(IngestError, match=r"Posture\.csv: source 'posture': file not found\. Check 'file' in "
                                          r"run\.toml\. Did you mean 'posture\.csv'\?"):
        _ingest(run, tmp_path)


def test_missing_required_channel_in_toml(run, tmp_path):
    _edit_toml(run, "[sources.posture.channels.lateral]", "[sources.posture.channels.yaw]")
    with pytest.raises(IngestError, match=r"run\.toml: source 'posture', signal 'lateral': required signal"):
        _ingest(run, tmp_path)


def test_missing_column_in_file_suggests(run, tmp_path):
    _edit_toml(run, 'column = "lateral_mm"', 'column = "lateral_m"')
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture', column 'lateral_m': has no column "
                                          r"'lateral_m'\. Did you mean 'lateral_mm'\?"):
        _ingest(run, tmp_path)


def test_unit_of_the_wrong_kind(run, tmp_path):
    _edit_toml(run, 'column = "P_left_kN"\nunit = "kN"', 'column = "P_left_kN"\nunit = "mm"')
    with pytest.raises(UnitError) as info:
        _ingest(run, tmp_path, "wheelset")
    msg = str(info.value)
    assert "wheelset.csv" in msg and "signal 'P_left'" in msg and "column 'P_left_kN'" in msg
    assert "unit 'mm' has dimension [length], which is not a force" in msg


def test_angle_unit_must_be_an_angle(run, tmp_path):
    _edit_toml(run, 'unit = "deg"', 'unit = "percent"')
    with pytest.raises(UnitError, match=r"signal 'roll'.*unit 'percent' is not an angle"):
        _ingest(run, tmp_path)


def test_unknown_unit(run, tmp_path):
    _edit_toml(run, 'unit = "mm"', 'unit = "furlongs_per_blob"')
    with pytest.raises(UnitError, match=r"signal 'lateral'.*not a unit pint knows"):
        _ingest(run, tmp_path)


def test_empty_file(run, tmp_path):
    (run / "posture.csv").write_bytes(b"")
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture': file is empty"):
        _ingest(run, tmp_path)


def test_header_only(run, tmp_path):
    (run / "posture.csv").write_text("time_s,roll_deg,lateral_mm\n")
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture': has a header but no data rows"):
        _ingest(run, tmp_path)


@pytest.mark.parametrize(("cut_after", "what"), [(b",", "has no value"), (b",-", "has a cell that is not a number")])
def test_truncated_mid_line(run, tmp_path, cut_after, what):
    """A file cut just after a delimiter (an empty cell), or inside a number (a lone minus sign): both are named
    as a truncated file, with what to do about it."""
    path = run / "posture.csv"
    data = path.read_bytes()
    cut = data.rfind(cut_after, 0, len(data) - 200) + len(cut_after)
    path.write_bytes(data[:cut])
    with pytest.raises(IngestError, match=rf"posture\.csv: source 'posture', column '(roll_deg|lateral_mm)': {what} "
                                          r"at data row \d+.*the file ends in the middle of a line") as info:
        _ingest(run, tmp_path)
    assert "copied while the logger was still writing" in str(info.value)


def _set_cell(run, row: int, value: str) -> None:
    """Line ``row`` of posture.csv (the header is line 0) gets ``value`` in its second column (roll)."""
    path = run / "posture.csv"
    lines = path.read_text().splitlines()
    cells = lines[row].split(",")
    cells[1] = value
    lines[row] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("cell", ["", "n/a", "truncated"])
def test_a_csv_parsed_into_memory_gives_the_errors_of_the_streamed_parse(run, tmp_path, cell):
    if cell == "truncated":
        data = (run / "posture.csv").read_bytes()
        (run / "posture.csv").write_bytes(data[: data.rfind(b",", 0, len(data) - 200) + 1])
    else:
        _set_cell(run, 10, cell)
    messages = []
    for in_memory in (False, True):
        with pytest.raises(IngestError) as info:
            _ingest(run, tmp_path / str(in_memory), in_memory=in_memory)
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "posture.csv: source 'posture', column " in messages[0]


def test_a_csv_without_empty_cells_is_not_scanned_again_for_them(run, tmp_path, monkeypatch):
    """The Parquet footer's null counts say there are none: the file just written is not read for them."""
    import polars as pl

    def refuse(*args, **kwargs):
        raise AssertionError("the ingested table was scanned for nulls")

    monkeypatch.setattr(pl, "scan_parquet", refuse)
    info, _ = _ingest(run, tmp_path)
    assert info["timebase"]["n_samples"] > 0


@pytest.mark.parametrize("statistics", [True, False])
def test_an_empty_cell_is_named_with_or_without_null_counts_in_the_footer(run, tmp_path, monkeypatch, statistics):
    import polars as pl

    sink = pl.LazyFrame.sink_parquet
    monkeypatch.setattr(pl.LazyFrame, "sink_parquet",
                        lambda self, *a, **kw: sink(self, *a, **kw, statistics=statistics))
    _set_cell(run, 10, "")
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture', column 'roll_deg': has no value at "
                                          r"data row 10: the cell is empty"):
        _ingest(run, tmp_path)


def test_non_numeric_cell(run, tmp_path):
    _set_cell(run, 10, "n/a")
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture', column 'roll_deg': has a cell that is "
                                          r"not a number at data row 10: 'n/a'"):
        _ingest(run, tmp_path)


def test_a_channel_with_no_finite_value_is_named(run, tmp_path):
    # before: sync crashed with "internal error (ValueError): array of sample points is empty"
    path = run / "posture.csv"
    lines = path.read_text().splitlines()
    rows = [line.split(",") for line in lines[1:]]
    path.write_text("\n".join([lines[0], *(",".join([r[0], "NaN", r[2]]) for r in rows)]) + "\n")
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture', signal 'roll', column 'roll_deg': has no "
                                          r"finite value in any of its \d+ samples .* Check column in "
                                          r"\[sources\.posture\.channels\.roll\]"):
        _ingest(run, tmp_path)
    outcome = process_run(run, tmp_path / "out2")
    assert outcome.errors[0]["stage"] == "ingest" and "internal error" not in outcome.errors[0]["message"]


def test_non_monotonic_time(run, tmp_path):
    path = run / "posture.csv"
    lines = path.read_text().splitlines()
    lines[20], lines[21] = lines[21], lines[20]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture', column 'time_s': time is not "
                                          r"monotonic: it goes backwards at data row 21"):
        _ingest(run, tmp_path)


def test_binary_named_csv(run, tmp_path):
    (run / "posture.csv").write_bytes(bytes(range(256)) * 8)
    with pytest.raises(IngestError, match=r"posture\.csv: source 'posture': is not a text file"):
        _ingest(run, tmp_path)


def test_unknown_key_gets_did_you_mean(run):
    _edit_toml(run, 'leeward_side = "right"', 'leeward_side = "right"\nleward_side = "left"')
    with pytest.raises(ConfigError, match=r"unknown key 'leward_side'\. Did you mean 'leeward_side'\?"):
        load_run_config(run)


def test_unknown_nested_key_gets_did_you_mean(run):
    _edit_toml(run, 'time = "time_s"\n', 'tiem = "time_s"\ntime = "time_s"\n')
    with pytest.raises(ConfigError, match=r"unknown key 'sources\.wheelset\.tiem'\. Did you mean 'time'\?"):
        load_run_config(run)


def test_unknown_signal_gets_did_you_mean(run):
    _edit_toml(run, "[sources.posture.channels.roll]", "[sources.posture.channels.rol]")
    with pytest.raises(ConfigError, match=r"has 'rol', which is not a posture signal\. Did you mean 'roll'"):
        load_run_config(run)


@pytest.mark.parametrize("bad", ["../outside.csv", "/etc/passwd", "a/../../b.csv", "C:\\\\data\\\\x.csv"])
def test_file_must_stay_inside_run_folder(run, bad):
    _edit_toml(run, 'file = "posture.csv"', f'file = "{bad}"')
    with pytest.raises(ConfigError, match=re.escape("must be a path inside the run folder")):
        load_run_config(run)


def test_symlink_out_of_run_folder_is_rejected(run, tmp_path):
    outside = tmp_path / "secret.csv"
    outside.write_text("time_s,roll_deg,lateral_mm\n0,0,0\n1,1,1\n")
    (run / "posture.csv").unlink()
    (run / "posture.csv").symlink_to(outside)
    with pytest.raises(IngestError, match="file lies outside the run folder"):
        _ingest(run, tmp_path)


def test_bad_toml_syntax(run):
    (run / "run.toml").write_text("leeward_side = \n")
    with pytest.raises(ConfigError, match=r"run\.toml: is not valid TOML"):
        load_run_config(run)


def test_errors_pickle_with_their_fields():
    err = IngestError("has no value", file="a.csv", source="posture", column="roll", row=3)
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is IngestError and str(back) == str(err) and back.row == 3 and back.column == "roll"
    assert isinstance(back, ValueError)


def test_failed_run_gets_failed_results(run, tmp_path):
    (run / "posture.csv").write_bytes(b"")
    outcome = process_run(run, tmp_path / "out")
    assert outcome.status == "failed"
    assert outcome.errors[0]["stage"] == "ingest"
    assert "file is empty" in outcome.errors[0]["message"]
