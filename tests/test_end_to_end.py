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
    """The fit's warnings of a posture channel's sign or unit, or of the leeward side, that look wrong."""
    return [w for w in results["warnings"] if any(m in w for m in ("lies below zero", "leeward_side =", "sign looks",
                                                                    "times the vehicle's analytic"))]


def test_the_simulated_campaign_draws_no_sign_warning(campaign):
    """Case B's reversed gust drives some peaks of D negative, which is no sign of a wrong leeward side."""
    _, _, results = campaign
    assert {run: _sign_warnings(r) for run, r in results.items()} == dict.fromkeys(results, [])


def test_a_posture_channel_or_a_leeward_side_the_other_way_round_is_named(tmp_path):
    """A camera whose roll (or lateral) is positive to the left gives C < 0 (or E < 0), which no vehicle has;
    a wrong leeward_side turns D, roll and lateral together, so C and E stay but the peaks of D go negative;
    a roll logged in rad and a lateral in m, both declared as the sample's deg and mm, give C and E 57 and
    1000 times too large; the two wheels' columns swapped turn C, E and the peaks together. Before, each ran
    through with no word; the analytic section showed them at most."""
    from fieldtest.runner.campaign_runs import process_campaign
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario
    from fieldtest.stages.params import Params, ReportParams

    base = simulate_to(Scenario(run_id="OK", case="A", duration_s=60.0, seed=5,
                                artefacts={"pulse": True, "posture_offset_s": 2.0}), tmp_path / "raw", fmt="csv")
    toml = (base / "run.toml").read_text()
    def scaled(text: str, column: str, unit: str, scale: float) -> str:
        channel = f'column = "{column}"\nunit = "{unit}"'
        return text.replace(channel, f"{channel}\nscale = {scale!r}")

    edits = {
        "ROLL": scaled(toml, "roll_deg", "deg", -1.0),
        "LATERAL": scaled(toml, "lateral_mm", "mm", -1.0),
        "UNITS": scaled(scaled(toml, "roll_deg", "deg", np.pi / 180), "lateral_mm", "mm", 1e-3),
        "LEEWARD": toml.replace('leeward_side = "right"', 'leeward_side = "left"'),
        "WHEELS": toml.replace('column = "P_right_kN"', 'column = "P_TMP"').replace(
            'column = "P_left_kN"', 'column = "P_right_kN"').replace('column = "P_TMP"', 'column = "P_left_kN"'),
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
    (wheels,) = got["WHEELS"]  # D's sign turned: C, E and the peaks all negative, one warning naming the wheels
    assert "D's sign looks the other way round" in wheels and "[sources.wheelset.channels.P_left]" in wheels
    roll_unit, lateral_unit = got["UNITS"]
    assert "close to the 57.3 times that a roll logged in rad but declared in deg gives" in roll_unit
    assert "[sources.posture.channels.roll]" in roll_unit
    assert "close to the 1000 times that a lateral logged in m but declared in mm gives" in lateral_unit
    # the campaign pools no run whose C or E has a sign no vehicle has
    from fieldtest.stages.campaign import aggregate

    doc = aggregate(tmp_path / "out", ["OK", "ROLL", "LATERAL", "LEEWARD"])
    assert doc["pooled"]["D3"]["runs"] == ["OK", "LEEWARD"]
    assert doc["excluded_from_pooling"]["ROLL"].startswith("D3's C below zero, which no vehicle has")
    assert doc["excluded_from_pooling"]["LATERAL"].startswith("D3's E below zero")


def test_plausibility_warnings_hold_back_where_the_data_do_not_decide():
    """An interval that reaches zero, a ratio to the analytic value within 5 times, without a vehicle file a C
    and an E below what no car body exceeds, and peaks of both signs (or one alone) draw no warning; just past
    each bound, each does."""
    from fieldtest.stages.fit_checks import plausibility_warnings

    def d3(C, E, half=0.01):
        return {"C_per_deg": C, "E_per_m": E,
                "ci95": {"C_per_deg": [C - half, C + half], "E_per_m": [E - half, E + half]}}

    analytic = {"C_per_deg": 0.05, "E_per_m": 4.0}
    peaks = [{"D": 0.8}, {"D": -0.7}]
    assert plausibility_warnings(d3(-0.005, 4.0), peaks, analytic, "right") == []  # C's interval reaches zero
    assert plausibility_warnings(d3(0.249, 0.81), peaks, analytic, "right") == []  # 4.98 and 1/4.94 times
    assert plausibility_warnings(d3(0.99, 99.0), peaks, None, "right") == []  # no vehicle: only what no car body has
    c, e = plausibility_warnings(d3(3.57, 3431.0), peaks, None, "right")  # a roll in rad, a lateral in m
    assert c.startswith("D3's C is 3.57 /deg: D would reach 1 (a wheel lifting) at 0.28 deg of roll")
    assert "A roll logged in rad but declared in deg gives 57.3 times the C" in c
    assert "at 0.291 mm of lateral" in e and "1000 times the E" in e
    assert plausibility_warnings(d3(0.05, 4.0), [{"D": -0.8}], analytic, "right") == []  # one peak decides nothing
    (c,) = plausibility_warnings(d3(0.251, 4.0), peaks, analytic, "right")
    assert c.startswith("D3's C is 0.251 /deg, 5.02 times the vehicle's analytic") and "close to" not in c
    (e,) = plausibility_warnings(d3(0.05, 0.79), peaks, analytic, "right")
    assert e.startswith("D3's E is 0.79 /m, 0.198 times")
    (lee,) = plausibility_warnings(d3(0.05, 4.0), [{"D": -0.8}, {"D": -0.1}], analytic, "left")
    assert "the right wheel carries more of the load" in lee
    # C and E both below zero with positive peaks: both posture channels turned (a camera facing backwards)
    c, e = plausibility_warnings(d3(-0.05, -4.0), [{"D": 0.8}, {"D": 0.7}], analytic, "right")
    assert "[sources.posture.channels.roll]" in c and "[sources.posture.channels.lateral]" in e
