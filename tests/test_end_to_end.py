"""Simulated runs through every stage that exists, checked against their ground truth."""

from __future__ import annotations

import json
import shutil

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


def _sign_warnings(results: dict) -> list[str]:
    return [w for w in results["warnings"] if "lies below zero" in w or "leeward_side =" in w]


def test_the_simulated_campaign_draws_no_sign_warning(campaign):
    """Case B's reversed gust drives some peaks of D negative, which is no sign of a wrong leeward side."""
    _, _, results = campaign
    assert {run: _sign_warnings(r) for run, r in results.items()} == dict.fromkeys(results, [])


def test_a_posture_channel_or_a_leeward_side_the_other_way_round_is_named(tmp_path):
    """A camera whose roll (or lateral) is positive to the left gives C < 0 (or E < 0), which no vehicle has;
    a wrong leeward_side turns D, roll and lateral together, so C and E stay but the peaks of D go negative.
    Before, each ran through with no word; the analytic section showed the opposite sign at most."""
    from fieldtest.runner.campaign_runs import process_campaign
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario
    from fieldtest.stages.params import Params, ReportParams

    base = simulate_to(Scenario(run_id="OK", case="A", duration_s=60.0, seed=5,
                                artefacts={"pulse": True, "posture_offset_s": 2.0}), tmp_path / "raw", fmt="csv")
    toml = (base / "run.toml").read_text()
    def turned(column: str, unit: str) -> str:
        channel = f'column = "{column}"\nunit = "{unit}"'
        return toml.replace(channel, f"{channel}\nscale = -1.0")

    edits = {
        "ROLL": turned("roll_deg", "deg"),
        "LATERAL": turned("lateral_mm", "mm"),
        "LEEWARD": toml.replace('leeward_side = "right"', 'leeward_side = "left"'),
    }
    for run_id, text in edits.items():
        assert text != toml, run_id
        shutil.copytree(base, tmp_path / "raw" / run_id)
        (tmp_path / "raw" / run_id / "run.toml").write_text(text.replace('run_id = "OK"', f'run_id = "{run_id}"'))
    outcomes = process_campaign(tmp_path / "raw", tmp_path / "out", params=Params(report=ReportParams(pdf=False)),
                                campaign=False)
    assert all(o.ok for o in outcomes), [o.errors for o in outcomes]
    got = {o.run_id: _sign_warnings(json.loads((tmp_path / "out" / o.run_id / "results.json").read_text()))
           for o in outcomes}
    assert got["OK"] == []
    (roll,), (lateral,), (leeward,) = got["ROLL"], got["LATERAL"], got["LEEWARD"]
    assert roll.startswith("D3's C is -0.0") and "scale = -1 in [sources.posture.channels.roll]" in roll
    assert "the vehicle's analytic C is +0.05" in roll
    assert lateral.startswith("D3's E is -") and "[sources.posture.channels.lateral]" in lateral
    assert "largest peaks of |D| is negative" in leeward and "leeward_side = 'left' in run.toml" in leeward
    # the campaign pools no run whose C or E has a sign no vehicle has
    from fieldtest.stages.campaign import aggregate

    doc = aggregate(tmp_path / "out", ["OK", "ROLL", "LATERAL", "LEEWARD"])
    assert doc["pooled"]["D3"]["runs"] == ["OK", "LEEWARD"]
    assert doc["excluded_from_pooling"]["ROLL"].startswith("D3's C below zero, which no vehicle has")
    assert doc["excluded_from_pooling"]["LATERAL"].startswith("D3's E below zero")
