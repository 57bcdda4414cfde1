"""`fieldtest init` drafts a run.toml that reads the files as they are, or names what is left to fill in."""

from __future__ import annotations

import datetime as dt
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from daq import START, ingest, posture_signals

from fieldtest.cli.main import cli
from fieldtest.io.draft import draft_run, match_signal

T, ROLL, LAT = posture_signals()
SAMPLE = Path(__file__).parent.parent / "data" / "raw" / "sample"


@pytest.mark.parametrize(("name", "signal", "unit"), [
    ("Roll [°]", "roll", "deg"), ("P_li kN", "P_left", "kN"), ("P_re [kN]", "P_right", "kN"),
    ("Querversatz (mm)", "lateral", "mm"), ("ay_axlebox_ms2", "ay_wheelset", "m/s^2"), ("Wankwinkel", "roll", None),
    ("dz_sec_left_mm", "dz_sec_left", "mm"), ("PPS", "sync", None), ("wind_dir_deg", "wind_direction", "deg"),
    ("Wheel load left [kN]", "P_left", "kN"), ("WheelLoad_R", "P_right", None), ("Radlast links [kN]", "P_left", "kN"),
    ("Querkraft rechts [kN]", "Q_right", "kN"), ("Führungskraft li", "Q_left", None), ("P1L", "P_left", None),
    ("Q2R [kN]", "Q_right", "kN"),
])
def test_names_map_to_signals(name, signal, unit):
    got, got_unit, _ = match_signal(name)
    assert (got, got_unit) == (signal, unit)


def test_unknown_names_are_not_guessed():
    assert match_signal("Temperatur_Lager") is None


@pytest.mark.parametrize(("name", "unit"), [
    ("Y_li [kN]", None),  # before: lateral, a displacement in kN
    ("Lateral", "kN"), ("Roll", "mm"), ("Speed", "deg"),  # the unit the file declares rules a signal out
    ("Y/Q left", None), ("Q/P re", None),  # before: Q_left, a quotient taken for a force
])
def test_a_name_is_never_taken_for_a_signal_of_another_kind(name, unit):
    assert match_signal(name, unit=unit) is None


def test_en14363_names_are_read_as_such():
    """EN 14363 calls the vertical wheel force Q and the lateral Y: with both and no P, Q is P and Y is Q."""
    from fieldtest.io.draft_names import en14363_names

    names = ["Q_li [kN]", "Q_re [kN]", "Y_li [kN]", "Y_re [kN]"]
    assert en14363_names(names) and en14363_names(["Q1L", "Q1R", "Y1L", "Y1R"])
    assert [match_signal(n, en14363=True)[0] for n in names] == ["P_left", "P_right", "Q_left", "Q_right"]
    assert not en14363_names(["P_li", "P_re", "Q_li", "Q_re"])  # the paper's own letters
    assert not en14363_names(["Q_li", "Q_re", "P_li", "Y_li"])  # a P of a side: not EN 14363
    assert not en14363_names(["Q_li", "Q_re", "y_cg"], {"y_cg": "mm"})  # y with no side: the displacement
    assert not en14363_names(["Q_li", "Q_re", "Y_li"], {"Y_li": "mm"})  # y in mm: a displacement


def _draft_and_ingest(run: Path, out: Path):
    text, todo = draft_run(run)
    (run / "run.toml").write_text(text)
    outcome, tables = ingest(run, out)
    return text, todo, outcome, tables


def _check_posture(tables, n=T.size):
    cols, _ = tables["posture"]
    assert cols["time_s"].size == n
    np.testing.assert_allclose(cols["roll_deg"], ROLL[:n], atol=1e-6)
    np.testing.assert_allclose(cols["lateral_m"], LAT[:n], atol=1e-8)


def test_catman_layout(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    rows = [f"{t:.6f}\t{r:.9f}\t{y * 1000:.9f}" for t, r, y in zip(T, ROLL, LAT)]
    (run / "posture.txt").write_text("\n".join(["catman Export", "Datei: R01.bin", "Zeit\tRollwinkel\tQuerversatz",
                                                "s\t°\tmm", *rows]) + "\n")
    text, todo, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert "delimiter = \"\\t\"" in text and "skip_rows = 2" in text and "units_row = true" in text
    _check_posture(tables)
    assert todo[0] == "leeward_side: the side the crosswind blows toward" and len(todo) == 2
    assert todo[1].startswith("[sources.wheelset]: no file with wheel forces (P_left, P_right) was found")


def test_dewesoft_layout_with_decimal_commas_and_cp1252(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    rows = [f"{t:.6f};{r:.9f};{y * 1000:.9f}".replace(".", ",") for t, r, y in zip(T, ROLL, LAT)]
    (run / "posture.csv").write_bytes("\r\n".join(["Dewesoft;R01", "Time;Roll;Lateral", "[s];[°];[mm]", *rows])
                                      .encode("cp1252"))
    text, _, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert 'decimal = ","' in text and 'encoding = "cp1252"  # CHECK' in text
    _check_posture(tables)


def test_camera_with_iso_stamps_at_50_hz(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    t, roll, lat = posture_signals(rate_hz=50.0)
    stamps = [(START + dt.timedelta(seconds=float(x))).isoformat(sep=" ", timespec="milliseconds") for x in t]
    (run / "camera.csv").write_text("\n".join(["timestamp,roll_deg,y_mm",
                                               *(f"{s},{r:.9f},{y * 1000:.9f}" for s, r, y in zip(stamps, roll, lat))])
                                    + "\n")
    text, _, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert 'time = "timestamp"' in text
    cols, meta = tables["posture"]
    assert cols["time_s"].size == t.size and meta["start"].startswith("2016-05-12T14:03:11.250")


@pytest.mark.parametrize(("metadata", "drafted", "start"), [
    (["Dewesoft X3", "Start time\t12.05.2016 14:03:11.250"], "2016-05-12T14:03:11.250 ", "2016-05-12T14:03:11.250000"),
    (['"imc FAMOS"', '"Datum:"\t"12.05.2016"', '"Uhrzeit:"\t"14:03:11,250"'], "2016-05-12T14:03:11.250 ",
     "2016-05-12T14:03:11.250000"),
    (["DIAdem", "Start\t2016-05-12T14:03:11.250+02:00"], "2016-05-12T14:03:11.250+02:00 ",
     "2016-05-12T12:03:11.250000"),
    (["# Recorder", "# Start: 2016-05-12 14:03:11.250 UTC"], "2016-05-12T14:03:11.250+00:00 ",
     "2016-05-12T14:03:11.250000+00:00"),
    (["Export date\t2016-05-13 08:00:00", "Start\t2016-05-12 14:03:11.250"], "2016-05-12T14:03:11.250 ",
     "2016-05-12T14:03:11.250000"),  # the start, not the day of the export
    (["Export", "Start time\t05/12/2016 14:03:11"], None, None),  # day or month first: not read
])
def test_a_start_in_the_metadata_lines_is_drafted(tmp_path, metadata, drafted, start):
    """Exports that give the start above the header get it in the draft, marked CHECK; ingest then uses it."""
    run = tmp_path / "R"
    run.mkdir()
    rows = [f"{t:.6f}\t{r:.9f}\t{y * 1000:.9f}" for t, r, y in zip(T, ROLL, LAT)]
    (run / "posture.txt").write_text("\n".join([*metadata, "Time\tRoll\tLateral", "s\tdeg\tmm", *rows]) + "\n")
    text, _, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    _check_posture(tables)
    start_lines = [line for line in text.splitlines() if line.startswith("start = ")]
    if start is None:
        assert start_lines == [] and "# start = " in text
        assert tables["posture"][1]["start"] is None
    else:
        assert len(start_lines) == 1 and start_lines[0].startswith(f"start = {drafted} # CHECK: from the file: "), text
        assert metadata[-1].replace("\t", "\\t") in start_lines[0], text
        assert tables["posture"][1]["start"].startswith(start), text


def test_a_start_beside_a_clock_that_does_not_begin_at_zero_says_which_time_it_is(tmp_path):
    """run.toml's start is the time of time 0; an export's start line may mean its first row, here at 1000 s."""
    run = tmp_path / "R"
    run.mkdir()
    for t0, says in ((1000.0, True), (0.0, False)):
        rows = [f"{t0 + t:.6f}\t{r:.9f}\t{y * 1000:.9f}" for t, r, y in zip(T, ROLL, LAT)]
        (run / "posture.txt").write_text("\n".join(["Start time\t12.05.2016 14:03:11", "Time\tRoll\tLateral",
                                                    "s\tdeg\tmm", *rows]) + "\n")
        text, _ = draft_run(run)
        note = "the first row is at 1000 s: if the line gives the first row's time, subtract 1000 s"
        assert (note in text) is says, text


def test_a_camera_stamped_in_milliseconds_gets_its_own_rate(tmp_path):
    """30 fps stamped in whole milliseconds (33, 33, 34 ms apart): the draft's nominal rate is 30 Hz, and
    ingest measures the same rate, so nothing warns that the rate is off."""
    run = tmp_path / "R"
    run.mkdir()
    t, roll, lat = posture_signals(duration_s=60.0, rate_hz=30.0)
    stamps = [(START + dt.timedelta(seconds=float(x))).isoformat(timespec="milliseconds") for x in t]
    (run / "camera.csv").write_text("\n".join(["timestamp,roll_deg,y_mm",
                                               *(f"{s},{r:.9f},{y * 1000:.9f}" for s, r, y in zip(stamps, roll, lat))])
                                    + "\n")
    text, _, outcome, _ = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert "nominal_rate_hz = 30  # CHECK" in text
    assert not any("off the nominal" in w for w in outcome.warnings), outcome.warnings


def test_millisecond_counter_gets_its_time_unit(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / "p.csv").write_text("\n".join(["t_ms,roll_deg,lateral_m", *(f"{round(x * 1e3, 6)},{r:.9f},{y:.9f}"
                                                                   for x, r, y in zip(T, ROLL, LAT))]) + "\n")
    text, todo, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert 'time_unit = "ms"' in text
    assert outcome.ok, (outcome.errors, text)
    _check_posture(tables)


def test_tdms_with_a_slow_group(tmp_path):
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    run = tmp_path / "R"
    run.mkdir()
    fast = {"wf_increment": 1 / 260, "wf_start_offset": 0.0, "unit_string": "deg"}
    with TdmsWriter(run / "p.tdms") as writer:
        writer.write_segment([GroupObject("DAQ"), ChannelObject("DAQ", "Roll", ROLL, properties=fast),
                              ChannelObject("DAQ", "Lateral", LAT, properties={**fast, "unit_string": "m"}),
                              GroupObject("GPS"),
                              ChannelObject("GPS", "Speed", np.full(100, 69.4),
                                            properties={"wf_increment": 0.1, "unit_string": "m/s"})])
    text, _, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert 'group = "DAQ"' in text
    assert outcome.ok, (outcome.errors, text)
    _check_posture(tables)


def test_an_unreadable_unfinalized_mdf4_is_named_and_leaves_no_copy_behind(tmp_path, monkeypatch):
    import tempfile

    from synth import write_simple_run

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))  # the temporary folder of the process
    run = write_simple_run(tmp_path / "M", "mdf4", duration_s=10.0)
    raw = (run / "posture.mf4").read_bytes()
    broken = bytearray(raw[:64] + bytes(range(256)) * 2)  # broken after its first block...
    broken[60:62] = (1).to_bytes(2, "little")  # ...and unfinalized: asammdf reads a finalized copy
    (run / "posture.mf4").write_bytes(bytes(broken))
    (run / "run.toml").unlink()
    result = CliRunner().invoke(cli, ["init", str(run)])
    assert result.exit_code == 1
    assert list(scratch.iterdir()) == []  # before: asammdf's copy of the file stayed there
    assert "holds no file with a posture log" in result.output
    assert "skipped posture.mf4: is not a readable MDF4 file" in result.output  # before: not said why
    assert (run / "posture.mf4").read_bytes() == bytes(broken)


def test_unmappable_columns_are_named_as_work_left(tmp_path):
    run = tmp_path / "R"
    run.mkdir()
    (run / "p.csv").write_text("\n".join(["time_s,roll_deg,chan7", *(f"{x:.6f},{r:.6f},{y:.6f}"
                                                                     for x, r, y in zip(T, ROLL, LAT))]) + "\n")
    text, todo, _, _ = _draft_and_ingest(run, tmp_path / "out")
    assert "[sources.posture.channels.lateral]: no column maps to it" in todo
    assert "# not mapped: chan7" in text
    (run / "p.csv").write_text("\n".join(["time_s,roll,lateral_m", *(f"{x:.6f},{r:.6f},{y:.6f}"
                                                                       for x, r, y in zip(T, ROLL, LAT))]) + "\n")
    text, todo = draft_run(run)
    assert "[sources.posture.channels.roll] unit" in todo and "CHECK: fill in the unit of 'roll'" in text


def test_init_never_overwrites_without_force(tmp_path):
    run = tmp_path / "R"
    shutil.copytree(SAMPLE / "R01", run)
    before = (run / "run.toml").read_text()
    result = CliRunner().invoke(cli, ["init", str(run)])
    assert result.exit_code == 2 and "--force" in result.output
    assert (run / "run.toml").read_text() == before
    printed = CliRunner().invoke(cli, ["init", str(run), "--stdout"])
    assert printed.exit_code == 0 and "[sources.posture]" in printed.output


def test_drafts_of_the_sample_runs_give_the_shipped_coefficients(tmp_path):
    from fieldtest.runner.campaign_runs import process_campaign
    from fieldtest.stages.params import Params, ReportParams

    params = Params(report=ReportParams(pdf=False))
    drafted = tmp_path / "drafted"
    for run in ("R01", "R02", "R03"):
        (drafted / run).mkdir(parents=True)
        for f in (SAMPLE / run).iterdir():
            if f.name != "run.toml":
                shutil.copy(f, drafted / run / f.name)
        result = CliRunner().invoke(cli, ["init", str(drafted / run)])
        assert result.exit_code == 0, result.output
    assert all(o.ok for o in process_campaign(drafted, tmp_path / "out_drafted", params=params, campaign=False))
    assert all(o.ok for o in process_campaign(SAMPLE, tmp_path / "out_shipped", params=params, campaign=False))
    for run in ("R01", "R02", "R03"):
        got = json.loads((tmp_path / "out_drafted" / run / "results.json").read_text())["fits"]["D3"]
        want = json.loads((tmp_path / "out_shipped" / run / "results.json").read_text())["fits"]["D3"]
        for key in ("C_per_deg", "E_per_m"):
            assert got[key] == pytest.approx(want[key], rel=0.01), (run, key)


def test_an_en14363_wheelset_tdms_beside_a_camera_is_drafted_and_read(tmp_path):
    """A German lab's TDMS names the vertical force Q and the lateral Y (EN 14363). Before, Q_li was drafted as
    fieldtest's lateral Q and Y_li as the posture's lateral displacement, and the file became the posture log."""
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    run = tmp_path / "R"
    run.mkdir()
    rng = np.random.default_rng(0)
    vert = {side: 60 + rng.standard_normal(T.size) for side in ("li", "re")}
    lat = {side: 5 + rng.standard_normal(T.size) for side in ("li", "re")}
    timing = {"wf_increment": 1 / 260, "wf_start_offset": 0.0, "wf_start_time": np.datetime64(START, "us")}
    kN = {**timing, "unit_string": "kN"}
    with TdmsWriter(run / "Radsatz_0001.tdms") as writer:
        writer.write_segment([GroupObject("Messdaten"),
                              *(ChannelObject("Messdaten", f"Q_{s}", vert[s], properties=kN) for s in vert),
                              *(ChannelObject("Messdaten", f"Y_{s}", lat[s], properties=kN) for s in lat),
                              ChannelObject("Messdaten", "Y/Q li", lat["li"] / vert["li"], properties=timing)])
    (run / "camera.csv").write_text("\n".join(["Time,Roll [deg],Lateral [mm]",
                                               *(f"{t:.6f},{r:.9f},{y * 1000:.9f}" for t, r, y in zip(T, ROLL, LAT))])
                                    + "\n")
    text, todo, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert '[sources.posture]\nformat = "csv"\nfile = "camera.csv"' in text
    assert '[sources.wheelset.channels.P_left]\ncolumn = "Q_li"  # CHECK: EN 14363 names, Q vertical' in text
    assert '[sources.wheelset.channels.Q_right]\ncolumn = "Y_re"  # CHECK: EN 14363' in text
    assert "# not mapped: Y/Q li" in text
    cols, _ = tables["wheelset"]
    np.testing.assert_allclose(cols["P_left_N"], vert["li"] * 1e3, rtol=1e-12)
    np.testing.assert_allclose(cols["Q_right_N"], lat["re"] * 1e3, rtol=1e-12)
    _check_posture(tables)
    assert not any(t.startswith("[sources.wheelset]") for t in todo)


def test_files_the_draft_does_not_use_are_named(tmp_path):
    """Before, a readable file whose names mapped to nothing, a file of neither role and a second posture log
    were dropped without a word, and a folder without wheel forces drafted no hint that calibration needs them."""
    run = tmp_path / "R"
    run.mkdir()
    rows = [f"{t:.6f},{r:.9f},{y:.9f}" for t, r, y in zip(T, ROLL, LAT)]
    (run / "a_posture.csv").write_text("\n".join(["time_s,roll_deg,lateral_m", *rows]) + "\n")
    (run / "b_camera2.csv").write_text("\n".join(["time_s,roll_deg,lateral_m", *rows]) + "\n")
    (run / "c_forces.csv").write_text("\n".join(["time_s,Wheel force left,Wheel force right", *rows]) + "\n")
    (run / "d_gps.csv").write_text("\n".join(["time_s,speed_kmh,position_km", *rows]) + "\n")
    text, todo = draft_run(run)
    assert 'file = "a_posture.csv"' in text
    assert "# skipped b_camera2.csv: another posture log; a_posture.csv was taken" in text
    assert ("# skipped c_forces.csv: no column name maps to a signal ('Wheel force left', 'Wheel force right')"
            in text)
    assert "# skipped d_gps.csv: maps only to position, speed, neither wheel forces (P) nor posture" in text
    assert any(t.startswith("[sources.wheelset]: no file with wheel forces") for t in todo), todo


def test_one_file_with_both_logs_drafts_both_sources_on_it(tmp_path):
    """One DAQ's file with the wheel forces and the posture. Before: drafted as a wheelset log alone, and then
    'holds no file with a posture log'."""
    run = tmp_path / "R"
    run.mkdir()
    rng = np.random.default_rng(1)
    loads = 60 + rng.standard_normal((2, T.size))
    (run / "daq.csv").write_text("\n".join(["time_s,P_left_kN,P_right_kN,roll_deg,lateral_mm,speed_kmh",
                                            *(f"{t:.6f},{a:.6f},{b:.6f},{r:.9f},{y * 1000:.9f},250.0"
                                              for t, a, b, r, y in zip(T, *loads, ROLL, LAT))]) + "\n")
    text, todo, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert text.count('file = "daq.csv"') == 2 and "one acquisition system, one clock" in text
    assert "[sources.wheelset.channels.speed]" in text and "[sources.posture.channels.speed]" not in text
    assert "not mapped" not in text
    _check_posture(tables)
    np.testing.assert_allclose(tables["wheelset"][0]["P_left_N"], loads[0] * 1e3, atol=1e-3)  # 6 decimals of kN
    assert not any(t.startswith("[sources.wheelset]") for t in todo)


def test_one_mdf4_logger_with_a_100_hz_imu_group_drafts_both_sources_at_their_rates(tmp_path):
    """One logger: wheel loads in a 260 Hz group, the posture in a 100 Hz IMU group. The draft gives both
    sources the one file, and the posture the IMU's rate, so ingest does not warn that it is off 260 Hz."""
    from asammdf import MDF, Signal

    run = tmp_path / "R"
    run.mkdir()
    t100, roll, lat = posture_signals(rate_hz=100.0)
    rng = np.random.default_rng(2)
    loads = 60 + rng.standard_normal((2, T.size))
    mdf = MDF(version="4.10")
    mdf.append([Signal(loads[0], T, name="Radlast_L", unit="kN"), Signal(loads[1], T, name="Radlast_R", unit="kN")],
               acq_name="Analog")
    mdf.append([Signal(roll, t100, name="IMU_Roll", unit="deg"), Signal(lat * 1e3, t100, name="Laser_Lateral",
                                                                       unit="mm")], acq_name="IMU")
    mdf.save(run / "logger.mf4")
    text, todo, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    assert text.count('file = "logger.mf4"') == 2
    posture = text[text.index("[sources.posture]"):]
    assert "nominal_rate_hz = 100  # CHECK" in posture and "nominal_rate_hz" not in text[:text.index(posture)]
    assert not any("off the nominal" in w for w in outcome.warnings), outcome.warnings
    np.testing.assert_allclose(tables["posture"][0]["roll_deg"], roll, rtol=1e-12)
    np.testing.assert_allclose(tables["wheelset"][0]["P_left_N"], loads[0] * 1e3, rtol=1e-12)


def test_one_tdms_file_with_a_100_hz_camera_group_drafts_both_sources_at_their_rates(tmp_path):
    from nptdms import ChannelObject, GroupObject, TdmsWriter

    run = tmp_path / "R"
    run.mkdir()
    t100, roll, lat = posture_signals(rate_hz=100.0)
    rng = np.random.default_rng(3)
    loads = 60 + rng.standard_normal((2, T.size))
    fast = {"wf_increment": 1 / 260, "wf_start_offset": 0.0, "unit_string": "kN"}
    slow = {"wf_increment": 0.01, "wf_start_offset": 0.0}
    with TdmsWriter(run / "daq.tdms") as writer:
        writer.write_segment([GroupObject("Radsatz"), ChannelObject("Radsatz", "P_li", loads[0], properties=fast),
                              ChannelObject("Radsatz", "P_re", loads[1], properties=fast),
                              ChannelObject("Radsatz", "Speed", np.full(T.size, 69.4),
                                            properties={**fast, "unit_string": "m/s"}),
                              GroupObject("Kamera"),
                              ChannelObject("Kamera", "Roll", roll, properties={**slow, "unit_string": "deg"}),
                              ChannelObject("Kamera", "Lateral", lat, properties={**slow, "unit_string": "m"})])
    text, _, outcome, tables = _draft_and_ingest(run, tmp_path / "out")
    assert outcome.ok, (outcome.errors, text)
    posture = text[text.index("[sources.posture]"):]
    assert "nominal_rate_hz = 100  # CHECK" in posture and "nominal_rate_hz" not in text[:text.index(posture)]
    assert posture.count('group = "Kamera"') == 1 and 'group = "Radsatz"' not in posture  # the source's own group
    assert not any("off the nominal" in w for w in outcome.warnings), outcome.warnings
    np.testing.assert_allclose(tables["posture"][0]["roll_deg"], roll, rtol=1e-12)
