"""The live monitor: a logger writing while it runs, the same numbers as predict, alarms and states."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fieldtest.core.models import MODELS
from fieldtest.core.monitor import Alarm, Decimator, Estimator

COEF = {"C_per_deg": 0.06, "E_per_m": 4.0, "j": -0.03}
FS = 260.0


def _coefficients(path: Path) -> Path:
    doc = {"schema": "fieldtest.coefficients/1", "model": "D3", **COEF, "se": {"C_per_deg": 0.0005, "E_per_m": 0.05},
           "prediction_interval": {"q025": -0.02, "q975": 0.02}, "filter": {"cutoff_hz": 2.0}}
    path.write_text(json.dumps(doc))
    return path


def _posture(t: np.ndarray, gusts: list[float], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Roll and lateral whose D = C·roll + E·y + j sits near 0.2 and rises to about 0.92 in each gust (4 s)."""
    rng = np.random.default_rng(seed)
    level = np.full(t.size, 0.2)
    for g in gusts:
        x = np.clip((t - g) / 4.0, 0.0, 1.0)
        level += 0.72 * np.sin(np.pi * x) ** 2
    sway = 0.03 * np.sin(2 * np.pi * 0.5 * t)
    D = level + sway
    lateral = 0.02 * (D - 0.2) + 0.002 * rng.standard_normal(t.size)
    roll = (D - COEF["j"] - COEF["E_per_m"] * lateral) / COEF["C_per_deg"]
    return roll, lateral


def _truth_alarms(t, gusts, limit=0.8):
    roll, lat = _posture(t, gusts)
    D = COEF["C_per_deg"] * roll + COEF["E_per_m"] * lat + COEF["j"]
    above = D > limit
    return t[1:][np.diff(above.astype(int)) == 1]


def test_alarm_states_have_hysteresis_and_a_minimum_duration():
    alarm = Alarm(warn=0.6, alarm=0.8, hysteresis=0.05, min_duration_s=0.1)
    t = np.arange(0, 4, 0.01)
    upper = np.where(t < 1, 0.5, np.where(t < 2, 0.85, np.where(t < 3, 0.77, 0.3)))
    upper[50] = 0.9  # one sample above: shorter than the minimum duration, no change
    changes = alarm.update(t, upper, np.ones(t.size, dtype=bool))
    assert [(round(c[0], 2), c[2], c[3]) for c in changes] == [(1.1, 0, 2), (3.1, 2, 0)]  # 0.77 is inside hysteresis


@pytest.mark.parametrize(("levels", "says"), [
    ({"warn": 0.9, "alarm": 0.5}, "0 < warn < alarm; got warn 0.9, alarm 0.5"),
    ({"warn": -0.1}, "got warn -0.1"),
    ({"hysteresis": 0.7}, "hysteresis 0.7 must be at least 0 and below warn 0.6"),
    ({"min_duration_s": -1.0}, "min_duration_s -1 must be at least 0"),
])
def test_alarm_levels_out_of_order_are_refused(levels, says):
    """A warn level above the alarm would raise 'alarm' with no 'warn' before it; a hysteresis
    as large as the warn level would never let the state fall back to 'ok'."""
    from fieldtest.errors import ConfigError

    with pytest.raises(ConfigError, match=says.replace("(", r"\(")):
        Alarm(**levels)


def test_monitor_and_predict_refuse_levels_out_of_order_before_writing_anything(tmp_path):
    from click.testing import CliRunner
    from synth import write_simple_run

    from fieldtest.cli.main import cli

    raw = tmp_path / "raw"
    write_simple_run(raw / "R01", "csv", duration_s=3.0)
    coefficients = _coefficients(tmp_path / "coefficients.json")
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["predict", str(raw), "--coefficients", str(coefficients), "--out", str(out),
                                      "--warning-level", "0.7", "--limit", "0.5"])
    assert result.exit_code == 2, result.output
    assert "warning_level 0.7 must be below limit 0.5" in result.output
    result = CliRunner().invoke(cli, ["predict", str(raw), "--coefficients", str(coefficients), "--out", str(out),
                                      "--limit", "-1"])
    assert result.exit_code == 2 and "limit: Input should be greater than 0 (got -1.0)" in result.output
    assert not out.exists()
    log = tmp_path / "events.jsonl"
    result = CliRunner().invoke(cli, ["monitor", "--replay", str(raw / "R01"), "--coefficients", str(coefficients),
                                      "--warn", "0.9", "--alarm", "0.5", "--out", str(log)])
    assert result.exit_code == 2 and "0 < warn < alarm" in result.output
    assert not log.exists()


def test_the_decimator_keeps_each_intervals_peak_across_chunks():
    est = Estimator(MODELS["D3"], COEF, None, (-0.02, 0.02), {})
    dec = Decimator(10.0)
    t = np.arange(0, 3, 1 / FS)
    roll, lat = _posture(t, [])
    roll[int(1.234 * FS)] += 0.0  # no spike: the despiker leaves clean data alone
    records = []
    for a in range(0, t.size, 37):  # chunks that do not line up with the output intervals
        for block in est.push(t[a:a + 37], {"roll_deg": roll[a:a + 37], "lateral_m": lat[a:a + 37]}):
            records += dec.push(block)
    records += dec.flush()
    bins = [int(np.floor(r["t"] * 10 + 1e-9)) for r in records]
    assert bins == sorted(set(bins)) and len(bins) == 30  # exactly one line per 0.1 s


def test_chunking_does_not_change_the_estimate():
    t = np.arange(0, 40, 1 / FS)
    roll, lat = _posture(t, [10.0])
    t = np.delete(t, np.s_[5000:5010])  # a gap
    roll, lat = np.delete(roll, np.s_[5000:5010]), np.delete(lat, np.s_[5000:5010])
    out = {}
    for n in (13, 260, t.size):
        est = Estimator(MODELS["D3"], COEF, None, (-0.02, 0.02), {})
        blocks = [b for a in range(0, t.size, n) for b in est.push(t[a:a + n], {"roll_deg": roll[a:a + n],
                                                                                 "lateral_m": lat[a:a + n]})]
        out[n] = (np.concatenate([b.D_hat for b in blocks]), np.concatenate([b.valid for b in blocks]))
    for n in (260, t.size):
        assert np.array_equal(out[n][1], out[13][1])
        np.testing.assert_allclose(out[n][0][out[n][1]], out[13][0][out[13][1]], atol=1e-9)


WRITER = r'''
import sys, time, os
from pathlib import Path
import numpy as np
sys.path.insert(0, sys.argv[3])
from test_monitor import _posture, FS
log, speed = Path(sys.argv[1]), float(sys.argv[2])
header = "# posture logger v2\ntime_s;roll_deg;lateral_mm\n"
def lines(t0, t1, origin, gusts):
    t = np.arange(t0, t1, 1 / FS)
    roll, lat = _posture(t, gusts)
    return [f"{tt - origin:.6f};{r:.5f};{y * 1000:.4f}\n".replace(".", ",") for tt, r, y in zip(t, roll, lat)]
def write(fh, rows):
    step = 260  # one second of log per write, paced at `speed`
    for a in range(0, len(rows), step):
        fh.write("".join(rows[a:a + step])); fh.flush(); time.sleep(1.0 / speed)
gusts = [12.0, 28.0, 52.0]
fh = log.open("w"); fh.write(header)
write(fh, lines(0, 20, 0, gusts))
rows = lines(20, 21, 0, gusts)
fh.write(rows[0][:7]); fh.flush(); time.sleep(0.3)  # a partial line, completed later
fh.write(rows[0][7:]); write(fh, rows[1:])
fh.close(); os.rename(log, log.with_suffix(".csv.1"))  # rotation: the logger starts a new file
fh = log.open("w"); fh.write(header)
write(fh, lines(21, 40, 0, gusts))
rows = lines(40, 48, 0, gusts); rows.insert(1000, "NaN;NaN;NaN\n" * 1)
write(fh, rows)
fh.write(header)  # the logger restarts into the same file: its clock starts again at 0
write(fh, lines(48, 64, 48, gusts))
fh.close()
'''


@pytest.mark.skipif(os.name != "posix", reason="SIGTERM ends the monitor")
def test_a_monitor_following_a_live_log_raises_every_alarm_and_no_false_one(tmp_path):
    (tmp_path / "run.toml").write_text('''leeward_side = "right"
[sources.posture]
format = "csv"
file = "posture.csv"
time = "time_s"
delimiter = ";"
decimal = ","
skip_rows = 1
[sources.posture.channels.roll]
column = "roll_deg"
unit = "deg"
[sources.posture.channels.lateral]
column = "lateral_mm"
unit = "mm"
''')
    log = tmp_path / "posture.csv"
    log.write_text("")
    coef = _coefficients(tmp_path / "coefficients.json")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    out = tmp_path / "monitor.jsonl"
    monitor = subprocess.Popen([sys.executable, "-m", "fieldtest", "monitor", str(log), "--coefficients", str(coef),
                                "--from-start", "--out", str(out), "--quiet"], env=env, stderr=subprocess.PIPE,
                               text=True)
    time.sleep(3.0)  # the monitor is up and following the empty file
    subprocess.run([sys.executable, "-c", WRITER, str(log), "20", str(Path(__file__).parent)], check=True, timeout=120)
    time.sleep(2.0)
    monitor.send_signal(signal.SIGTERM)
    _, err = monitor.communicate(timeout=60)
    assert monitor.returncode == 143, err
    assert err.strip().splitlines()[-1] == "fieldtest: stopped (SIGTERM)"  # a monitor has no runs to keep
    summary = json.loads(Path(f"{out}.summary.json").read_text())
    events = summary["events"]
    alarms = [(e["epoch"], e["t"]) for e in events if e["to"] == "alarm"]
    # the truth on the logger's clock: gusts at 12 and 28 s, and at 52 s, which is 4 s after the restart
    t = np.arange(0, 64, 1 / FS)
    truth = _truth_alarms(t, [12.0, 28.0, 52.0])
    expected = [(0, float(truth[0])), (0, float(truth[1])), (1, float(truth[2]) - 48.0)]
    assert len(alarms) == len(expected), events
    for (epoch, t_alarm), (epoch_true, t_true) in zip(alarms, expected, strict=True):
        assert epoch == epoch_true
        # the band's upper edge crosses 0.8 before D does; the alarm comes at most the filter delay
        # and the minimum duration after D crosses
        assert t_true - 1.0 <= t_alarm <= t_true + summary["filter_delay_s"] + 0.1 + 0.05, (t_alarm, t_true)
    quiet = [e for e in events if e["epoch"] == 0 and (e["t"] < 10.0 or 35.0 < e["t"] < 45.0)]
    assert quiet == []  # no state change on the quiet stretches
    assert summary["counts"]["rotations"] == 1 and summary["counts"]["clock_resets"] == 1
    assert summary["counts"]["bad_lines"] == 0  # the partial line was completed, the headers recognised
    assert summary["latency_s"]["median"] is not None  # measured, and reported
    print(f"monitor latency: median {summary['latency_s']['median'] * 1e3:.1f} ms, "
          f"max {summary['latency_s']['max'] * 1e3:.1f} ms; filter delay {summary['filter_delay_s']:.3f} s")
    records = [r for r in map(json.loads, out.read_text().splitlines()) if "event" not in r]
    assert len(records) > 500 and all(r["utc"].endswith("+00:00") for r in records)
    # nothing written beside the log
    assert sorted(p.name for p in tmp_path.iterdir()) == ["coefficients.json", "monitor.jsonl",
                                                           "monitor.jsonl.summary.json", "posture.csv",
                                                           "posture.csv.1", "run.toml"]


def test_a_replayed_run_gives_predicts_numbers_and_every_exceedance(sim_campaign, tmp_path):
    """After the filter settles, the monitor's D̂ is predict's, delayed by the causal filter's group delay."""
    from fieldtest.io.runconfig import load_run_config
    from fieldtest.io.tables import read_table
    from fieldtest.runner.campaign_runs import load_coefficients, predict_campaign, predict_params
    from fieldtest.runner.monitor import MonitorSettings, ReplayFeed, Session, estimator_for

    out = sim_campaign[0]
    run = out.parent / "raw" / "PULSE"
    doc = load_coefficients(out / "coefficients.json")
    import shutil

    one = tmp_path / "raw"
    shutil.copytree(run, one / "PULSE")
    [outcome] = predict_campaign(one, tmp_path / "pred", params=predict_params(doc))
    assert outcome.ok, outcome.errors
    pred, _ = read_table(tmp_path / "pred" / "PULSE" / "predict" / "predicted.parquet")
    predicted = json.loads((tmp_path / "pred" / "PULSE" / "results.json").read_text())["prediction"]

    config = load_run_config(run)
    clock = iter(np.arange(0.0, 1e6, 0.05)).__next__
    feed = ReplayFeed(run, config, speed=1.0, clock=clock)
    settings = MonitorSettings(rate_hz=FS)  # every grid sample
    lines: list[str] = []
    session = Session(feed, estimator_for(doc, config, settings, file="c"), config, settings, lines.append, clock=clock)
    while not feed.done:
        session.step()
    summary = session.finish()
    recs = [json.loads(line) for line in lines if '"event"' not in line]
    t = np.array([r["t"] for r in recs])
    d_hat = np.array([np.nan if r["D_hat"] is None else r["D_hat"] for r in recs])
    batch = np.interp(t - summary["filter_delay_s"], pred["time_s"], np.where(pred["valid"], pred["D_hat"], np.nan))
    both = np.isfinite(d_hat) & np.isfinite(batch)
    assert both.mean() > 0.9
    span = np.nanmax(pred["D_hat"]) - np.nanmin(pred["D_hat"])
    # the limit: a causal filter's delay is not the same at every frequency of the band
    assert np.max(np.abs(d_hat[both] - batch[both])) < 0.02 * span
    alarms = [e for e in summary["events"] if e["to"] == "alarm"]
    for exc in predicted["exceedances"]:  # every exceedance predict finds, the monitor raises
        assert any(exc["start_s"] - 2.0 <= e["t"] <= exc["end_s"] + 0.5 for e in alarms), (exc, alarms)
    assert all(p.get("D_measured") is not None for p in summary["peaks"])  # D̂ beside the wheelset's D
    times = sorted(p["t"] for p in summary["peaks"])
    assert len(times) > 1 and min(np.diff(times)) >= 3.0  # one peak per gust, not ten samples of one


def _spec(**extra):
    from fieldtest.io.runconfig import SourceSpec

    return SourceSpec(format="csv", file="p.csv", time="t", channels={
        "roll": {"column": "roll", "unit": "deg"}, "lateral": {"column": "y", "unit": "mm"}}, **extra)


def test_a_followed_file_that_is_truncated_is_read_again_from_its_start(tmp_path):
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed

    log = tmp_path / "p.csv"
    log.write_text("t,roll,y\n0.0,1.0,2.0\n0.1,1.1,2.1\n")
    feed = LogFeed(FileFollower(log, from_start=True), LineParser(_spec(), file=str(log)))
    got = feed.poll()
    assert got.t.tolist() == [0.0, 0.1] and got.columns["lateral"].tolist() == pytest.approx([0.002, 0.0021])
    log.write_text("t,roll,y\n5.0,3.0,4.0\n")  # the logger truncated and started over
    got = feed.poll()
    assert "truncated" in got.notes
    assert feed.poll().t.tolist() == [5.0]


def test_a_truncated_log_skips_its_metadata_lines_again(tmp_path):
    """A logger that starts its file over writes its metadata lines (skip_rows) again: they are skipped, not
    counted as lines that could not be read."""
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed

    log = tmp_path / "p.csv"
    log.write_text("Logger X\nStart 2016-05-12\nt,roll,y\n0.0,1.0,2.0\n0.1,1.1,2.1\n")
    feed = LogFeed(FileFollower(log, from_start=True), LineParser(_spec(skip_rows=2), file=str(log)))
    assert feed.poll().bad_lines == 0
    log.write_text("Logger X\nStart 2016-05-12\nt,roll,y\n5.0,3.0,4.0\n")  # truncated, and written anew
    assert "truncated" in feed.poll().notes
    got = feed.poll()
    assert got.t.tolist() == [5.0] and got.bad_lines == 0


def test_a_follower_started_late_resumes_at_the_end_with_the_files_header(tmp_path):
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed

    log = tmp_path / "p.csv"
    log.write_text("t;y;roll\n0,0;1,0;2,0\n")  # the columns in another order, European CSV
    feed = LogFeed(FileFollower(log), LineParser(_spec(delimiter=";", decimal=","), file=str(log)))
    assert feed.poll().t.size == 0  # what was written before the monitor started is skipped
    with log.open("a") as fh:
        fh.write("0,5;3,0;4,")  # a partial line
    assert feed.poll().t.size == 0
    with log.open("a") as fh:
        fh.write("5\n")
    got = feed.poll()
    assert got.t.tolist() == [0.5] and got.columns["roll"].tolist() == [4.5]
    assert got.columns["lateral"][0] == pytest.approx(0.003)


def test_a_folder_of_rolling_files_is_read_file_after_file(tmp_path):
    from fieldtest.io.follow import FolderFollower, LineParser, LogFeed

    (tmp_path / "log-0001.csv").write_text("t,roll,y\n0.0,1,1\n0.1,1,1\n")
    feed = LogFeed(FolderFollower(tmp_path, "*.csv", from_start=True), LineParser(_spec(), file=str(tmp_path)))
    assert feed.poll().t.tolist() == [0.0, 0.1]
    (tmp_path / "log-0002.csv").write_text("t,roll,y\n0.2,1,1\n")
    with (tmp_path / "log-0001.csv").open("a") as fh:
        fh.write("0.15,1,1")  # the last line of the old file, never finished with a newline
    got = feed.poll()
    assert got.t.tolist() == [0.15] and got.notes == ["next file log-0002.csv"]
    assert feed.poll().t.tolist() == [0.2]


def test_on_alarm_runs_the_command_with_the_event(tmp_path):
    from fieldtest.core.models import MODELS
    from fieldtest.io.follow import Samples
    from fieldtest.io.runconfig import parse_run_config
    from fieldtest.runner.monitor import MonitorSettings, Session

    t = np.arange(0, 20, 1 / FS)
    roll, lat = _posture(t, [8.0])

    class Feed:
        start, done = None, False

        def poll(self):
            self.done = True
            return Samples(t, {"roll": roll, "lateral": lat})

    config = parse_run_config('leeward_side = "right"\n[sources.posture]\nformat = "csv"\nfile = "p.csv"\n'
                              'time = "t"\n[sources.posture.channels.roll]\ncolumn = "r"\nunit = "deg"\n'
                              '[sources.posture.channels.lateral]\ncolumn = "y"\nunit = "m"\n')
    hook = tmp_path / "events.jsonl"
    est = Estimator(MODELS["D3"], COEF, None, (-0.02, 0.02), {})
    session = Session(Feed(), est, config, MonitorSettings(), lambda line: None, on_alarm=f"cat >> {hook}")
    session.step()
    session.finish()
    deadline = time.time() + 10
    while not (hook.is_file() and hook.read_text().endswith("}")) and time.time() < deadline:
        time.sleep(0.05)
    event = json.loads(hook.read_text())
    assert event["event"] == "state" and event["to"] == "alarm" and event["D_hat"] > 0.7


def test_standard_input_is_followed_to_its_end(tmp_path):
    toml = tmp_path / "posture.toml"
    toml.write_text('leeward_side = "left"\n[sources.posture]\nformat = "csv"\nfile = "p.csv"\ntime = "t"\n'
                    '[sources.posture.channels.roll]\ncolumn = "roll"\nunit = "deg"\n'
                    '[sources.posture.channels.lateral]\ncolumn = "y"\nunit = "m"\n')
    t = np.arange(0, 20, 1 / FS)
    roll, lat = _posture(t, [8.0])
    text = "t,roll,y\n" + "".join(f"{a:.6f},{-r:.5f},{-y:.6f}\n" for a, r, y in zip(t, roll, lat, strict=True))
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")}
    done = subprocess.run([sys.executable, "-m", "fieldtest", "monitor", "-", "--run-toml", str(toml),
                           "--coefficients", str(_coefficients(tmp_path / "c.json")), "--from-start"],
                          input=text, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    lines = [json.loads(x) for x in done.stdout.splitlines()]
    records = [x for x in lines if "event" not in x]
    assert len(records) == 200  # 20 s at 10 lines per second
    # leeward left: the log's signs are flipped back, and the gust raises the alarm
    assert [x["to"] for x in lines if x.get("event") == "state"] == ["warn", "alarm", "warn", "ok"]
    assert "4 state change(s)" in done.stderr  # the summary


@pytest.mark.parametrize(("stamp", "time_format"), [("2016-05-12T14:03:11.{ms:03d}", None),
                                                    ("12.05.2016 14:03:11,{ms:03d}", "%d.%m.%Y %H:%M:%S,%f")])
def test_a_date_time_column_is_followed_with_its_stamps(tmp_path, stamp, time_format):
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed

    log = tmp_path / "p.csv"
    rows = "".join(f"{stamp.format(ms=ms)};1,5;2,5\n" for ms in range(0, 1000, 250))
    log.write_text("t;roll;y\n" + rows)
    spec = _spec(delimiter=";", decimal=",", **({"time_format": time_format} if time_format else {}))
    import datetime as dt

    china = dt.timezone(dt.timedelta(hours=8))
    feed = LogFeed(FileFollower(log, from_start=True), LineParser(spec, file=str(log), zone=china))
    got = feed.poll()
    assert got.t.tolist() == [0.0, 0.25, 0.5, 0.75] and got.columns["roll"].tolist() == [1.5] * 4
    assert feed.start == dt.datetime(2016, 5, 12, 6, 3, 11, tzinfo=dt.UTC)  # local stamps, taken as UTC+8


def test_units_come_from_the_units_row_and_are_checked_against_run_toml(tmp_path):
    from fieldtest.errors import IngestError
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed
    from fieldtest.io.runconfig import SourceSpec

    log = tmp_path / "p.csv"
    log.write_text("t\troll\ty\ns\t[deg]\t[mm]\n0.0\t1.0\t20.0\n")  # a catman-style export
    spec = SourceSpec(format="csv", file="p.csv", time="t", delimiter="\t", units_row=True,
                      channels={"roll": {"column": "roll"}, "lateral": {"column": "y"}})
    got = LogFeed(FileFollower(log, from_start=True), LineParser(spec, file=str(log))).poll()
    assert got.columns["lateral"].tolist() == [0.02] and got.columns["roll"].tolist() == [1.0]
    wrong = spec.model_copy(update={"channels": {"roll": spec.channels["roll"],
                                                 "lateral": spec.channels["lateral"].model_copy(update={"unit": "m"})}})
    with pytest.raises(IngestError, match=r"the file declares lateral in '\[mm\]' but run.toml says unit = 'm'"):
        LogFeed(FileFollower(log, from_start=True), LineParser(wrong, file=str(log))).poll()


_IMC = ('"imc FAMOS ASCII"\r\n"Datum:";"12.05.2016"\r\n"Zeit";"Wankwinkel";"Querversatz"\r\n"s";"\u00b0";"mm"\r\n'
        + "".join(f"{0.1 * i:.1f};{0.5 + i:.3f};{2.0 * i:.2f}\r\n".replace(".", ",") for i in range(5)))
_CATMAN = "catman Export\nZeit\tRoll\tLateral\n# a comment line\ns\tdeg\tmm\n" + "".join(
    f"{0.1 * i:.1f}\t{i}\t{2 * i}\n" for i in range(5))
_STAMPS = "time,roll,lateral\n" + "".join(f"2016-05-12T14:03:{11 + i}.250Z,{i},{2 * i}\n" for i in range(5))
_DIADEM = "Zeit;Roll;Lateral\n" + "".join(f"12.05.2016 14:03:{11 + i},2500000;{i};{2 * i}\n" for i in range(5))
_EPOCH = "t_us,roll,lateral\n" + "".join(f"{1463061791250000 + 100000 * i},{i},{2 * i}\n" for i in range(5))
_ROWS = "".join(f"{0.1 * i:.1f},{i},{2 * i}\n" for i in range(5))
_NAMES = ("time", "roll", "lateral")


@pytest.mark.parametrize(("text", "encoding", "keys", "names"), [
    (_IMC, "cp1252", {"delimiter": ";", "decimal": ",", "skip_rows": 2, "units_row": True, "encoding": "cp1252"},
     ("Zeit", "Wankwinkel", "Querversatz")),
    (_CATMAN, "utf-8", {"delimiter": "\t", "skip_rows": 1, "units_row": True}, ("Zeit", "Roll", "Lateral")),
    ("\ufeff" + "time,roll,lateral\n" + _ROWS, "utf-8", {}, _NAMES),
    ('"time","roll","lateral"\n' + "".join(f'"{0.1 * i:.1f}","{i}","{2 * i}"\n' for i in range(5)), "utf-8", {},
     _NAMES),
    (_STAMPS, "utf-8", {}, _NAMES),
    (_DIADEM, "utf-8", {"delimiter": ";", "time_format": "%d.%m.%Y %H:%M:%S,%f"}, ("Zeit", "Roll", "Lateral")),
    (_EPOCH, "utf-8", {"time_unit": "us"}, ("t_us", "roll", "lateral")),
    ("#time|roll|lateral\n" + _ROWS.replace(",", "|"), "utf-8", {"delimiter": "|", "comment": ""},
     ("#time", "roll", "lateral")),
], ids=["imc", "catman", "utf8-bom", "quoted-numbers", "iso-stamps", "7-digit-fractions", "unix-microseconds",
        "hash-header"])
def test_a_followed_log_is_read_as_ingest_reads_it(tmp_path, text, encoding, keys, names):
    """An imc export (quoted cells, cp1252 with its degree sign, decimal commas), a catman export with a comment
    line, a UTF-8 file with a byte-order mark, a log that quotes every cell, ISO stamps: the monitor's follower
    gives the samples ingest gives."""
    import tomli_w
    from daq import ingest

    from fieldtest.io.follow import FileFollower, LineParser, LogFeed
    from fieldtest.io.runconfig import SourceSpec

    run = tmp_path / "R"
    run.mkdir()
    (run / "p.csv").write_bytes(text.encode(encoding))
    time, roll, lat = names
    lateral = {} if keys.get("units_row") else {"unit": "mm"}  # else from the units row
    source = {"format": "csv", "file": "p.csv", "time": time, **keys,  # roll in counts of 0.01 deg, less 0.5 deg
              "channels": {"roll": {"column": roll, "scale": 0.01, "offset": -0.5, "unit": "deg"},
                           "lateral": {"column": lat, **lateral}}}
    (run / "run.toml").write_text(tomli_w.dumps({"leeward_side": "right", "sources": {"posture": source}}))
    outcome, tables = ingest(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    cols, meta = tables["posture"]
    feed = LogFeed(FileFollower(run / "p.csv", from_start=True), LineParser(SourceSpec.model_validate(source),
                                                                            file="p.csv"))
    got = feed.poll()
    assert got.bad_lines == 0 and got.t.size == 5
    np.testing.assert_allclose(got.t, cols["time_s"])
    np.testing.assert_allclose(got.columns["roll"], cols["roll_deg"])
    np.testing.assert_allclose(got.columns["lateral"], cols["lateral_m"])


@pytest.mark.parametrize(("units_row", "roll", "says"), [
    (True, {"column": "roll", "scale": 0.01}, "has scale or offset but no unit"),
    (False, {"column": "roll"}, "has no unit: run.toml gives none and the file declares none"),
    (True, {"column": "roll", "unit": "rad"}, "the file declares roll in 'deg' but run.toml says unit = 'rad'"),
])
def test_the_follower_resolves_units_as_ingest_does(tmp_path, units_row, roll, says):
    """The same rules, and the same message, for the units of a log followed and of the same log ingested."""
    import tomli_w
    from daq import error_of, ingest

    from fieldtest.errors import FieldtestError
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed
    from fieldtest.io.runconfig import SourceSpec

    run = tmp_path / "R"
    run.mkdir()
    (run / "p.csv").write_text("t,roll,y\n" + ("s,deg,mm\n" if units_row else "") + "0.0,1.0,2.0\n0.1,1.0,2.0\n")
    source = {"format": "csv", "file": "p.csv", "time": "t", "units_row": units_row,
              "channels": {"roll": roll, "lateral": {"column": "y", "unit": "mm"}}}
    (run / "run.toml").write_text(tomli_w.dumps({"leeward_side": "right", "sources": {"posture": source}}))
    assert says in error_of(ingest(run, tmp_path / "out")[0])
    with pytest.raises(FieldtestError, match=re.escape(says)):
        LogFeed(FileFollower(run / "p.csv", from_start=True), LineParser(SourceSpec.model_validate(source),
                                                                         file="p.csv")).poll()


def test_a_utf16_log_is_refused_with_the_encoding_that_would_do(tmp_path):
    """Its line ends are two bytes, which a follower splitting at newline bytes would cut in half."""
    from fieldtest.errors import ConfigError, IngestError
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed

    with pytest.raises(ConfigError, match="utf-16 is not one.*Have the logger write UTF-8"):
        LineParser(_spec(encoding="utf-16"), file="p.csv")
    LineParser(_spec(encoding="utf-8-sig"), file="p.csv")  # a byte-order mark, then single-byte line ends
    log = tmp_path / "p.csv"
    log.write_text("t,roll,y\n0.0,1.0,2.0\n", encoding="utf-16")
    with pytest.raises(IngestError, match="is UTF-16 text.*Have the logger write UTF-8"):
        LogFeed(FileFollower(log, from_start=True), LineParser(_spec(), file=str(log))).poll()


def test_a_log_without_the_time_column_in_its_header_says_so(tmp_path):
    from fieldtest.errors import IngestError
    from fieldtest.io.follow import FileFollower, LineParser, LogFeed

    log = tmp_path / "p.csv"
    log.write_text("time;roll;y\n" + "0.0;1.0;2.0\n" * 60)  # semicolons, where run.toml says commas
    feed = LogFeed(FileFollower(log, from_start=True), LineParser(_spec(), file=str(log)))
    with pytest.raises(IngestError, match=r"no header line with the time column 't' in its first 50 lines .*"
                                          r"Check time, delimiter and skip_rows"):
        feed.poll()


def test_a_folder_without_files_of_run_tomls_suffix_says_what_it_holds(tmp_path):
    """The logger writes .txt files where run.toml names a .csv: the monitor says which files it waits for, and
    which it sees, instead of waiting in silence."""
    from click.testing import CliRunner

    from fieldtest.cli.main import cli

    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "part-0001.txt").write_text("t,roll,y\n0.0,1.0,2.0\n")
    (logs / "run.toml").write_text('leeward_side = "right"\n[sources.posture]\nformat = "csv"\nfile = "live.csv"\n'
                                   'time = "t"\nchannels.roll = {column = "roll", unit = "deg"}\n'
                                   'channels.lateral = {column = "y", unit = "mm"}\n')
    result = CliRunner().invoke(cli, ["monitor", str(logs), "--coefficients", str(_coefficients(tmp_path / "c.json")),
                                      "--seconds", "0.3", "--quiet"])
    assert result.exit_code == 0, result.output
    assert (f"following {logs}: its files matching *.csv (the suffix of file = 'live.csv' in [sources.posture]), in "
            "name order; none there yet, and it holds 1 other file(s) (part-0001.txt): if the logger "
            "writes those, give file a name with their suffix") in result.stderr
    (logs / "live-0001.csv").write_text("t,roll,y\n0.0,1.0,2.0\n")
    result = CliRunner().invoke(cli, ["monitor", str(logs), "--coefficients", str(tmp_path / "c.json"),
                                      "--seconds", "0.3", "--quiet"])
    assert "*.csv (the suffix of file = 'live.csv' in [sources.posture]), in name order\n" in result.stderr


def test_a_log_that_does_not_exist_yet_is_named_with_the_way_to_wait_for_it(tmp_path):
    from fieldtest.errors import IngestError
    from fieldtest.io.follow import FileFollower

    with pytest.raises(IngestError, match="notyet.csv: does not exist. For a log the logger has yet to create, give "
                                          "the folder it writes into as SOURCE"):
        FileFollower(tmp_path / "notyet.csv")
