"""Samples inside a gap are invalid, and no later stage ever uses them."""

from __future__ import annotations

import json

import numpy as np
from synth import P_STATIC_N, simple_sources

from fieldtest.io.store import read_json
from fieldtest.io.tables import read_table
from fieldtest.io.writers import write_run
from fieldtest.runner.run import process_run

FS = 260.0


def test_gap_samples_never_reach_a_later_stage(tmp_path):
    sources = simple_sources(duration_s=60.0, f_hz=0.59)
    posture, wheelset = sources["posture"], sources["wheelset"]
    gap = (posture.time_s > 30.0) & (posture.time_s < 31.0)  # tracking lost for a second
    posture.time_s = posture.time_s[~gap]
    posture.signals = {k: v[~gap] for k, v in posture.signals.items()}
    # While the posture system was blind, the wheelset logged garbage: D would read 0.95.
    # (It sits 0.35 s inside the gap: the garbage disturbs the offset that cross-correlation
    # finds, and must not be paired with real posture samples through that error.)
    # Those samples have no posture partner, so nothing downstream may see them.
    during = (wheelset.time_s > 30.35) & (wheelset.time_s < 30.65)
    wheelset.signals["P_right"] = np.where(during, P_STATIC_N * 1.95, wheelset.signals["P_right"])
    wheelset.signals["P_left"] = np.where(during, P_STATIC_N * 0.05, wheelset.signals["P_left"])
    run = write_run(tmp_path / "raw" / "GAP", sources, fmt="csv", run_id="GAP")
    out = tmp_path / "out"
    outcome = process_run(run, out)
    assert outcome.ok, outcome.errors

    aligned, _ = read_table(out / "GAP" / "sync" / "aligned.parquet")
    assert abs(read_json(out / "GAP" / "sync" / "clock.json")["offset_s"]) < 0.3
    inside = (aligned["time_s"] > 30.3) & (aligned["time_s"] < 30.7)
    assert not aligned["valid"][inside].any()
    assert np.all(np.isnan(aligned["roll_deg"][inside]))

    filtered, _ = read_table(out / "GAP" / "filter" / "filtered.parquet")
    ok = filtered["valid"].astype(bool)
    near = (filtered["time_s"] > 29.8) & (filtered["time_s"] < 31.2)
    assert not ok[near].any()  # the gap plus the filter's edge trim
    true_max = np.abs(0.13 * 1.5 + 1.8 * 0.03 + 0.01) + 0.03
    assert np.nanmax(np.abs(filtered["D"][ok])) < true_max  # the garbage left no trace
    assert np.all(np.isnan(filtered["D"][~ok]))

    results = json.loads((out / "GAP" / "results.json").read_text())
    assert abs(results["spectra"]["D"]["dominant_hz"] - 0.59) <= results["spectra"]["D"]["uncertainty_hz"]
