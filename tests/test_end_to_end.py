"""Simulated runs through every stage that exists, checked against their ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fieldtest.io.store import read_json
from fieldtest.io.tables import read_table

FS = 260.0


@pytest.fixture(scope="module")
def campaign(sim_campaign):
    return sim_campaign


def test_pulse_recovers_offset_drift_and_physical_lag(campaign):
    _, truth, results = campaign
    sync, t = results["PULSE"]["sync"], truth["PULSE"]["sync"]
    assert sync["method"] == "pulse"
    assert abs(sync["offset_s"] - t["offset_s"]) < 1 / FS
    assert abs(sync["drift_ppm"] - t["drift_ppm"]) < 5.0
    assert sync["physical_lag_s"] == pytest.approx(t["physical_lag_s"]["roll_deg"], abs=0.01)
    assert sync["physical_lag_s"] < 0  # the wheel forces lead the car-body


@pytest.mark.parametrize("run", ["XCORR", "LEFT"])
def test_xcorr_recovers_offset_plus_the_physical_lead(campaign, run):
    out, truth, results = campaign
    sync, t = results[run]["sync"], truth[run]["sync"]
    assert sync["method"] == "xcorr"
    assert "physical_lag_s" not in sync  # only a pulse can separate lag from clock offset
    signal = read_json(out / run / "sync" / "clock.json")["details"]["signal"]
    assert signal == "roll_deg+lateral_m"
    # the correlation absorbs the lead of D over the posture combination that explains it best
    assert abs(sync["offset_s"] - (t["offset_s"] + t["physical_lag_s"][signal])) < 0.05
    assert abs(sync["offset_s"] - t["offset_s"]) < 0.25


@pytest.mark.parametrize("run", ["PULSE", "XCORR", "LEFT"])
def test_dominant_frequencies_match_the_truth(campaign, run):
    _, truth, results = campaign
    for key in ("roll", "lateral", "D"):
        got, want = results[run]["spectra"][key], truth[run]["spectra"][key]
        # the same estimator on the clean simulated signal: gaps, spikes, sync and resampling
        # must not move the peak by more than the uncertainty the pipeline states
        assert abs(got["dominant_hz"] - want["dominant_hz"]) <= got["uncertainty_hz"], (key, got, want)


def test_spikes_are_counted_and_gaps_are_invalid(campaign):
    out, truth, results = campaign
    res = results["PULSE"]
    assert any("removed" in w and "spike" in w for w in res["warnings"])
    summary = json.loads((out / "PULSE" / "sync" / "summary.json").read_text())
    assert sum(summary["results"]["quality"]["spikes_removed"].values()) == 4
    assert summary["results"]["quality"]["invalid_samples"] > 0


def test_posture_rebuilt_from_deflections_matches_the_posture_log(campaign):
    out, _, _ = campaign
    cols, _ = read_table(out / "PULSE" / "filter" / "filtered.parquet")
    ok = cols["valid"].astype(bool)
    # the posture log has a roll bias of 0.05 deg and a lateral bias of 2 mm; the deflections have none
    # (posture noise 0.02 deg, low-passed to 2 Hz: σ ≈ 0.004 deg; 0.02 is five σ)
    np.testing.assert_allclose(cols["roll_from_deflections_deg"][ok] + 0.05, cols["roll_deg"][ok], atol=0.02)
    # Eq. 12 leaves out the wheelsets' own offset from the track: a few mm under strong
    # wind, plus the track irregularity the wheelsets do not follow exactly
    diff = cols["lateral_m"][ok] - 0.002 - cols["lateral_from_deflections_m"][ok]
    assert np.abs(diff).max() < 0.012
    assert np.corrcoef(cols["lateral_m"][ok], cols["lateral_from_deflections_m"][ok])[0, 1] > 0.99


def test_leeward_left_run_is_in_the_leeward_frame(campaign):
    out, truth, _ = campaign
    cols, _ = read_table(out / "LEFT" / "filter" / "filtered.parquet")
    ok = cols["valid"].astype(bool)
    D = cols["D"][ok]
    assert D.max() > 0.3 and D.min() < -0.3  # Case B: the reversed gust drives D negative
    peak = max(truth["LEFT"]["peaks"], key=lambda p: abs(p["D"]))
    i = int(np.argmin(np.abs(cols["time_s"] - peak["time_s"])))
    assert np.sign(cols["D"][i]) == np.sign(peak["D"])
