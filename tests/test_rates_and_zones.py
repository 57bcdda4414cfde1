"""Systems at their own rates, dropped frames and time zones, through the whole pipeline."""

from __future__ import annotations

import datetime as dt
import json

import numpy as np
import pytest
from daq import START

from fieldtest.io.writers import SourceData, write_run
from fieldtest.runner.run import process_run
from fieldtest.stages.params import Params, ReportParams

C, E, J = 0.13, 1.8, 0.01
DURATION_S = 90.0


def roll_deg(t):
    return 1.5 * np.sin(2 * np.pi * 0.59 * t) + 0.5 * np.sin(2 * np.pi * 1.3 * t + 1.0)


def lateral_m(t):
    return 0.03 * np.sin(2 * np.pi * 0.59 * t + 0.4) + 0.01 * np.sin(2 * np.pi * 0.23 * t)


def _campaign_run(folder, posture_t, *, posture_start=START, **run):
    t_w = np.arange(int(DURATION_S * 260)) / 260
    D = C * roll_deg(t_w) + E * lateral_m(t_w) + J
    sources = {
        "wheelset": SourceData(t_w, {"P_left": 70e3 * (1 - D), "P_right": 70e3 * (1 + D)}, start=START),
        "posture": SourceData(posture_t, {"roll": roll_deg(posture_t), "lateral": lateral_m(posture_t)},
                              start=posture_start),
    }
    return write_run(folder, sources, fmt="csv", run_id=folder.name, vehicle="crh2-paper", **run)


def _process(run, out):
    outcome = process_run(run, out, params=Params(report=ReportParams(pdf=False)))
    return outcome, json.loads((out / run.name / "results.json").read_text())


@pytest.mark.parametrize(("rate_hz", "drop", "resolution_s"), [(100.0, 0.02, None), (50.0, 0.0, None),
                                                             (30.0, 0.02, 1e-3)])
def test_a_camera_at_its_own_rate_is_processed_in_full(tmp_path, rate_hz, drop, resolution_s):
    """Also a 30 fps camera that stamps its frames in whole milliseconds: 33, 33 and 34 ms apart."""
    rng = np.random.default_rng(3)
    t = np.arange(int(DURATION_S * rate_hz)) / rate_hz
    if resolution_s:
        t = np.round(t / resolution_s) * resolution_s
    keep = np.ones(t.size, dtype=bool)
    keep[1:-1] = rng.random(t.size - 2) >= drop  # single dropped frames, as a camera loses them
    run = _campaign_run(tmp_path / "R", t[keep])
    text = (run / "run.toml").read_text()
    (run / "run.toml").write_text(text.replace('[sources.posture]\n', f'[sources.posture]\nnominal_rate_hz = {rate_hz}\n'))
    outcome, res = _process(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    quality = json.loads((tmp_path / "out" / "R" / "sync" / "summary.json").read_text())["results"]["quality"]
    assert quality["invalid_samples"] / quality["grid_samples"] < 0.02
    assert not any("off the nominal" in w for w in res["warnings"])
    fit = res["fits"]["D3"]
    assert fit["C_per_deg"] == pytest.approx(C, rel=0.02) and fit["E_per_m"] == pytest.approx(E, rel=0.02)
    t_w = np.arange(int(DURATION_S * 260)) / 260
    true_max = np.max(C * roll_deg(t_w) + E * lateral_m(t_w) + J)
    assert res["safety"]["D_max"] == pytest.approx(true_max, rel=0.02)


def test_start_with_an_offset_beside_a_naive_one_gives_the_right_offset(tmp_path):
    t = np.arange(int(DURATION_S * 260)) / 260
    berlin = dt.timezone(dt.timedelta(hours=2))
    run = _campaign_run(tmp_path / "R", t, posture_start=(START + dt.timedelta(hours=2)).replace(tzinfo=berlin))
    outcome, res = _process(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    assert res["sync"]["offset_s"] == pytest.approx(0.0, abs=0.01)


def test_stamps_a_whole_number_of_hours_apart_name_the_zone_problem(tmp_path):
    t = np.arange(int(DURATION_S * 260)) / 260
    run = _campaign_run(tmp_path / "R", t, posture_start=START + dt.timedelta(hours=2))  # local time, naive
    outcome, res = _process(run, tmp_path / "out")
    assert not outcome.ok
    message = res["errors"][0]["message"]
    assert "differ by +2.00 h" in message and "Set 'timezone' in run.toml" in message
    # the fix: the posture system's own zone
    text = (run / "run.toml").read_text()
    (run / "run.toml").write_text(text.replace('[sources.posture]\n', '[sources.posture]\ntimezone = "+02:00"\n'))
    outcome, res = _process(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    assert res["sync"]["offset_s"] == pytest.approx(0.0, abs=0.01)
