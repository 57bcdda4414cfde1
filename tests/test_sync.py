"""Clock sync on synthetic pairs with a known offset and drift; the leeward frame; indices."""

from __future__ import annotations

import numpy as np
import pytest

from fieldtest.core import indices
from fieldtest.core.sync import rising_edges, sync_by_pulse, sync_by_start
from fieldtest.core.xcorr import sync_by_xcorr
from fieldtest.errors import SyncError

FS = 260.0


class Pair:
    """A wheelset and a posture log of one motion, on two clocks: t_w = offset + (1 + drift) t_p."""

    def __init__(self, *, offset_s, drift_ppm, duration_s=300.0, seed=0, pulse=True):
        rng = np.random.default_rng(seed)
        freqs = rng.uniform(0.2, 1.5, 12)
        phases = rng.uniform(0, 2 * np.pi, (2, 12))
        amps = rng.uniform(0.3, 1.0, (2, 12))
        self.roll = lambda t: (amps[0] * np.sin(2 * np.pi * freqs * t[:, None] + phases[0])).sum(1)  # noqa: E731
        self.lat = lambda t: 0.01 * (amps[1] * np.sin(2 * np.pi * freqs * t[:, None] + phases[1])).sum(1)  # noqa: E731
        self.t_w = np.arange(int(duration_s * FS)) / FS
        self.D = 0.13 * self.roll(self.t_w) + 1.8 * self.lat(self.t_w) + 0.01 + 0.002 * rng.standard_normal(self.t_w.size)
        n_p = int((duration_s - offset_s - 2) * FS)
        self.t_p = np.arange(n_p) / FS
        at_w = offset_s + (1 + drift_ppm * 1e-6) * self.t_p
        self.posture = {"roll_deg": self.roll(at_w), "lateral_m": self.lat(at_w)}
        edges = np.cumsum(rng.uniform(2.0, 6.0, int(duration_s / 2)))
        edges = edges[edges < duration_s - 1]
        level = lambda t: np.where((t[:, None] >= edges) & (t[:, None] < edges + 0.1), 5.0, 0.0).max(1)  # noqa: E731
        self.sync_w = level(self.t_w)
        self.sync_p = level(at_w)


@pytest.mark.parametrize("drift_ppm", [80.0, -80.0])
def test_pulse_gives_offset_within_a_sample_and_drift_within_5_ppm(drift_ppm):
    pair = Pair(offset_s=4.321, drift_ppm=drift_ppm)
    clock = sync_by_pulse(rising_edges(pair.t_w, pair.sync_w), rising_edges(pair.t_p, pair.sync_p),
                          coarse_offset_s=4.321 + 1.3, search_s=10.0, sfreq_hz=FS)
    assert clock.method == "pulse"
    assert abs(clock.offset_s - 4.321) < 1 / FS
    assert abs(clock.drift_ppm - drift_ppm) < 5.0
    assert clock.quality > 0.8
    assert clock.warnings == []


@pytest.mark.parametrize("drift_ppm", [80.0, -80.0])
def test_xcorr_gives_offset_within_015_s(drift_ppm):
    pair = Pair(offset_s=6.5, drift_ppm=drift_ppm, seed=4)
    clock = sync_by_xcorr(pair.t_w, pair.D, pair.t_p, pair.posture, coarse_offset_s=6.5 - 1.4, search_s=10.0,
                          sfreq_hz=FS, window_s=30.0)
    assert clock.method == "xcorr"
    assert abs(clock.offset_s - 6.5) < 0.15
    assert abs(clock.drift_ppm - drift_ppm) < 20.0  # measured from windows along the 5-minute record
    assert clock.quality > 0.9


def test_xcorr_fails_cleanly_on_unrelated_signals():
    pair = Pair(offset_s=3.0, drift_ppm=0.0, duration_s=120.0)
    noise = np.random.default_rng(9).standard_normal(pair.t_p.size)
    with pytest.raises(SyncError, match="D does not correlate with posture"):
        sync_by_xcorr(pair.t_w, pair.D, pair.t_p, {"roll_deg": noise}, coarse_offset_s=3.0, search_s=5.0, sfreq_hz=FS)


def test_periodic_pulse_is_disambiguated_by_start_stamps():
    t_w = np.arange(int(120 * FS)) / FS
    edges = np.arange(1.0, 119.0, 1.0)  # a plain 1 Hz PPS: every whole-second offset matches
    sync_w = np.where(((t_w[:, None] >= edges) & (t_w[:, None] < edges + 0.1)).any(1), 5.0, 0.0)
    t_p = np.arange(int(110 * FS)) / FS
    at_w = 3.25 + t_p
    sync_p = np.where(((at_w[:, None] >= edges) & (at_w[:, None] < edges + 0.1)).any(1), 5.0, 0.0)
    clock = sync_by_pulse(rising_edges(t_w, sync_w), rising_edges(t_p, sync_p), coarse_offset_s=3.5,
                          search_s=10.0, sfreq_hz=FS)
    assert abs(clock.offset_s - 3.25) < 1 / FS
    assert any("ambiguous" in w for w in clock.warnings)


def test_start_stamps_are_the_last_resort():
    clock = sync_by_start(2.0)
    assert (clock.method, clock.offset_s, clock.drift_ppm) == ("start", 2.0, 0.0)
    with pytest.raises(SyncError, match="neither a sync pulse"):
        sync_by_start(None)


def test_rising_edges_are_interpolated():
    t = np.arange(10) / 10.0
    v = np.array([0, 0, 0, 2.5, 5, 5, 0, 0, 5, 5], dtype=float)
    np.testing.assert_allclose(rising_edges(t, v), [0.3, 0.75])


def test_wind_reversal_makes_D_change_sign():
    # leeward right: a gust to the right loads the right wheel; then the wind reverses
    P_right = np.array([80e3, 95e3, 60e3])
    P_left = np.array([80e3, 65e3, 100e3])
    cols = indices.leeward_frame({"P_left_N": P_left, "P_right_N": P_right, "roll_deg": np.array([0.0, 1.0, -1.5])},
                                 "right")
    D, ok = indices.overturning(cols["P_lee_N"], cols["P_wind_N"])
    np.testing.assert_allclose(D, [0.0, 30 / 160, -40 / 160])
    assert ok.all()
    # the same physical event logged by a vehicle whose leeward side is the left
    mirrored = indices.leeward_frame({"P_left_N": P_right, "P_right_N": P_left, "roll_deg": np.array([0.0, -1.0, 1.5])},
                                     "left")
    D2, _ = indices.overturning(mirrored["P_lee_N"], mirrored["P_wind_N"])
    np.testing.assert_allclose(D2, D)
    np.testing.assert_allclose(mirrored["roll_deg"], cols["roll_deg"])


def test_D_is_undefined_where_the_wheelset_is_unloaded():
    D, ok = indices.overturning(np.array([50e3, 10.0, 60e3]), np.array([50e3, -5.0, 40e3]))
    assert ok.tolist() == [True, False, True]
    assert np.isnan(D[1])


def test_unloading_equals_D_and_QP():
    P_lee, P_wind = np.array([90e3]), np.array([50e3])
    D, _ = indices.overturning(P_lee, P_wind)
    np.testing.assert_allclose(indices.unloading(P_lee, P_wind), D)
    np.testing.assert_allclose(indices.derailment(np.array([20e3]), P_lee, min_load=1e3), [20 / 90])
    np.testing.assert_allclose(indices.overturning_static(P_lee, P_wind, static_load=140e3), [40 / 140])


def test_posture_from_deflections_eqs_7_to_12():
    b_S, b_P = 1.23, 1.0
    theta_B, theta_Ws = np.deg2rad(1.5), np.deg2rad(0.4)
    roll, lat = indices.posture_from_deflections(
        -b_S * theta_B, b_S * theta_B, -b_P * theta_Ws, b_P * theta_Ws, np.array(0.03), np.array(0.004),
        b_S_m=b_S, b_P_m=b_P)
    assert roll == pytest.approx(1.9)
    assert lat == pytest.approx(0.034)


def test_periodic_motion_is_flagged_ambiguous_and_stamps_decide():
    t_w = np.arange(int(120 * FS)) / FS
    D = 0.2 * np.sin(2 * np.pi * 0.59 * t_w)  # a pure sine: every period correlates as well
    t_p = np.arange(int(100 * FS)) / FS
    roll = 1.5 * np.sin(2 * np.pi * 0.59 * (3.0 + t_p))
    clock = sync_by_xcorr(t_w, D, t_p, {"roll_deg": roll}, coarse_offset_s=3.2, search_s=10.0, sfreq_hz=FS)
    assert abs(clock.offset_s - 3.0) < 0.05
    assert any("ambiguous" in w and "the one nearest the expected 3.200 s was taken (3.0" in w
               for w in clock.warnings), clock.warnings


@pytest.mark.parametrize("duration_s", [300.0, 60.0])
def test_the_offsets_standard_error_matches_its_error_for_pulse_and_xcorr(duration_s):
    """Over many pairs, the error of the mapped time at the middle of the record, in standard errors.

    300 s: the drift windows measure it. 60 s: too short for the drift; four shorter windows
    measure it, with what the unmeasured drift does along the record (so it is larger).
    """
    z = {"pulse": [], "xcorr": []}
    for seed in range(8):
        offset, drift = 3.0 + 0.37 * seed, -60.0 + 17.0 * seed
        pair = Pair(offset_s=offset, drift_ppm=drift, seed=seed, duration_s=duration_s)
        edges_p = rising_edges(pair.t_p, pair.sync_p)
        clocks = {
            "pulse": (sync_by_pulse(rising_edges(pair.t_w, pair.sync_w), edges_p, coarse_offset_s=offset + 1.0,
                                    search_s=10.0, sfreq_hz=FS), edges_p.mean()),
            "xcorr": (sync_by_xcorr(pair.t_w, pair.D, pair.t_p, pair.posture, coarse_offset_s=offset + 1.0,
                                    search_s=10.0, sfreq_hz=FS, window_s=30.0), pair.t_p.mean()),
        }
        for method, (clock, middle) in clocks.items():
            error = clock.to_wheelset(middle) - (offset + (1 + drift * 1e-6) * middle)
            assert clock.offset_se_s > 0
            z[method].append(error / clock.offset_se_s)
        pulse, xcorr = clocks["pulse"][0], clocks["xcorr"][0]
        assert pulse.offset_se_dof == pulse.details["pairs_fitted"] - 2
        # a line through the drift windows, or the mean of four shorter ones
        assert xcorr.offset_se_dof == (xcorr.details["windows"] - 2 if duration_s == 300.0 else 3)
    for method, values in z.items():
        assert np.max(np.abs(values)) < 4.0, (method, values)
        assert 0.25 < np.std(values) < 2.0, (method, values)  # neither blind nor hugely pessimistic


def test_start_stamps_carry_their_stated_accuracy_and_xcorr_measures_even_ten_seconds():
    assert sync_by_start(1.5).offset_se_s == 1.0  # clocks set by hand: good to a second or two
    assert sync_by_start(1.5).quality == 0.1
    clock = sync_by_start(1.5, se_s=2e-6)  # both systems on PTP time
    assert clock.quality == pytest.approx(0.998)
    assert clock.to_dict()["offset_se_s"] == 2e-6 and clock.offset_se_dof is None
    assert "taken as good to 2e-06 s (sync.start_se_s" in clock.warnings[0]
    pair = Pair(offset_s=2.0, drift_ppm=0.0, duration_s=14.0, seed=2)  # 10 s of posture: four windows of 2.5 s
    clock = sync_by_xcorr(pair.t_w, pair.D, pair.t_p, pair.posture, coarse_offset_s=2.5, search_s=3.0,
                          sfreq_hz=FS, window_s=30.0)
    assert abs(clock.offset_s - 2.0) < 4 * clock.offset_se_s < 0.01


def _run_with(raw, out, *overrides):
    from click.testing import CliRunner

    from fieldtest.cli.main import cli

    args = ["run", str(raw), "--out", str(out), "--set", "report.pdf=false"]
    for item in overrides:
        args += ["--set", item]
    return CliRunner().invoke(cli, args)


def test_sync_method_start_for_clocks_on_common_time_and_a_method_that_cannot_run_says_so(tmp_path):
    """Two systems on PTP time: their stamps are exact, and `sync.method = "start"` with their accuracy gives
    the offset, the truth's C and E (cross-correlation would absorb the lead of D), and small intervals."""
    import json

    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    raw = tmp_path / "raw"
    simulate_to(Scenario(run_id="PTP", case="field", duration_s=180.0, seed=21,
                         artefacts={"posture_offset_s": 2.5, "posture_drift_ppm": 0.0, "start_error_s": 0.0}),
                raw, fmt="csv")
    truth = json.loads((raw / "truth" / "PTP.json").read_text())
    results = {}
    for method in ("auto", "start"):
        result = _run_with(raw, tmp_path / method, f"sync.method={method}", "sync.start_se_s=2e-6")
        assert result.exit_code == 0, result.output
        results[method] = json.loads((tmp_path / method / "PTP" / "results.json").read_text())
    start, auto = results["start"], results["auto"]
    assert auto["sync"]["method"] == "xcorr" and start["sync"]["method"] == "start"
    assert start["sync"]["offset_s"] == pytest.approx(2.5, abs=1e-6)
    assert start["sync"]["offset_se_s"] == 2e-6
    f = start["fits"]["D3"]
    clean = truth["fits_clean"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        assert f["ci95"][key][0] <= clean[key] <= f["ci95"][key][1], key
        assert f["se_clock"][key] < 0.01 * f["se_hac"][key]  # microseconds do not move C and E
    assert abs(f["C_per_deg"] / clean["C_per_deg"] - 1) < abs(auto["fits"]["D3"]["C_per_deg"] / clean["C_per_deg"] - 1)
    # on true time the lead of D is measured, as with a pulse, and what cross-correlation would do
    assert start["sync"]["physical_lag_s"] == pytest.approx(truth["sync"]["physical_lag_s"]["roll_deg"], abs=0.01)
    assert start["sync_effect"]["lag_s"] == start["sync"]["physical_lag_s"]
    assert any("measured on the start stamps' common time" in n for n in start["notes"])
    assert "physical_lag_s" not in auto["sync"] and auto.get("sync_effect") is None
    # a method the run cannot use fails the run, with what would do
    result = _run_with(raw, tmp_path / "pulse", "sync.method=pulse")
    assert result.exit_code != 0
    failed = json.loads((tmp_path / "pulse" / "PTP" / "results.json").read_text())
    message = failed["errors"][0]["message"]
    assert "no sync channel (sync_V) in the wheelset and the posture log" in message, message
    assert "'auto' tries the pulse, cross-correlation and the start stamps in turn" in result.output + message


def test_the_campaign_pools_runs_on_true_time_and_leaves_cross_correlated_ones_out(tmp_path):
    """Start stamps good to 1 ms count as true time, as a pulse does; stamps of clocks set by hand do not."""
    import json

    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario
    from fieldtest.stages.campaign import aggregate

    out = tmp_path / "out"
    for seed, run_id in enumerate(("PTP", "HAND", "XC")):
        simulate_to(Scenario(run_id=run_id, case="A", duration_s=60.0, seed=seed), tmp_path / "raw", fmt="csv")
    result = _run_with(tmp_path / "raw", out)  # no pulse: all three by cross-correlation
    assert result.exit_code == 0, result.output
    for run_id, sync in (("PTP", {"method": "start", "offset_se_s": 2e-6}),
                         ("HAND", {"method": "start", "offset_se_s": 1.0})):
        path = out / run_id / "results.json"  # as start stamps on common time, and set by hand, would have it
        doc = json.loads(path.read_text())
        doc["sync"] |= sync
        path.write_text(json.dumps(doc))
    doc = aggregate(out, ["HAND", "PTP", "XC"])
    assert doc["pooled"]["D3"]["runs"] == ["PTP"]
    assert set(doc["excluded_from_pooling"]) == {"HAND", "XC"}
    why = doc["excluded_from_pooling"]["XC"]
    assert why.startswith("clocks aligned by cross-correlation; "), why
    assert doc["excluded_from_pooling"]["HAND"].startswith("clocks aligned by start stamps; ")
    assert "runs on true time (one clock, a pulse, or start stamps good to 1 ms) are pooled" in why


def test_one_acquisition_system_that_logs_both_is_one_clock(tmp_path):
    """A DAQ that records the wheel forces and the posture in one file has one clock. Before, sync treated its
    two sources as two clocks: it warned that a start stamp was missing and aligned them by cross-correlation,
    which found a lead of D as an offset and moved C by about a quarter. Now `auto` takes the one clock: offset
    0, no clock error, the lead of D measured, and C and E as the clean signals give them."""
    import json
    import shutil

    import polars as pl

    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    sim = simulate_to(Scenario(run_id="ONE", case="field", duration_s=180.0, seed=21,
                               artefacts={"posture_offset_s": 0.0, "posture_drift_ppm": 0.0, "start_error_s": 0.0}),
                      tmp_path / "sim", fmt="csv")
    truth = json.loads((tmp_path / "sim" / "truth" / "ONE.json").read_text())
    w, p = pl.read_csv(sim / "wheelset.csv"), pl.read_csv(sim / "posture.csv")
    n = min(w.height, p.height)
    assert (w["time_s"][:n] == p["time_s"][:n]).all()  # the simulator's two logs on one clock, sample for sample
    raw = tmp_path / "raw" / "ONE"
    raw.mkdir(parents=True)
    w[:n].hstack(p[:n].drop("time_s")).write_csv(raw / "daq.csv")
    (raw / "run.toml").write_text((sim / "run.toml").read_text().replace('"wheelset.csv"', '"daq.csv"')
                                  .replace('"posture.csv"', '"daq.csv"'))
    results = {}
    for method in ("auto", "xcorr"):
        result = _run_with(raw.parent, tmp_path / method, f"sync.method={method}")
        assert result.exit_code == 0, result.output
        results[method] = json.loads((tmp_path / method / "ONE" / "results.json").read_text())
    one, xcorr = results["auto"], results["xcorr"]
    assert one["sync"] | {"physical_lag_s": None} == {"method": "shared", "offset_s": 0.0, "offset_se_s": 0.0,
                                                       "offset_se_dof": None, "drift_ppm": 0.0, "quality": 1.0,
                                                       "physical_lag_s": None}
    assert not any("start stamp is missing" in w for w in one["warnings"])
    assert one["sync"]["physical_lag_s"] == pytest.approx(truth["sync"]["physical_lag_s"]["roll_deg"], abs=0.01)
    f, clean = one["fits"]["D3"], truth["fits_clean"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        assert f["ci95"][key][0] <= clean[key] <= f["ci95"][key][1], key
        assert f["se_clock"][key] == 0.0
    assert abs(f["C_per_deg"] / clean["C_per_deg"] - 1) < 0.05 < abs(xcorr["fits"]["D3"]["C_per_deg"]
                                                                     / clean["C_per_deg"] - 1)
    assert any("one acquisition system" in n for n in one["notes"])
    html = (tmp_path / "auto" / "ONE" / "report.html").read_text(encoding="utf-8")
    assert "one clock (shared)" in html and "the two panels are the same" in html
    # two files that one system wrote on one clock: `sync.method = "shared"` says so
    shutil.copytree(sim, tmp_path / "two" / "ONE")
    result = _run_with(tmp_path / "two", tmp_path / "shared", "sync.method=shared")
    assert result.exit_code == 0, result.output
    two = json.loads((tmp_path / "shared" / "ONE" / "results.json").read_text())
    assert (two["sync"]["method"], two["sync"]["offset_s"]) == ("shared", 0.0)
    assert two["sync"]["physical_lag_s"] == pytest.approx(one["sync"]["physical_lag_s"], abs=1e-3)
