"""The calibration model: fits against simulated truth, honest intervals, CerrD, analytic
coefficients, campaign pooling and monitoring."""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner

from fieldtest.cli.main import cli
from fieldtest.core.analytic import closed_form, static_solve
from fieldtest.core.models import MODELS
from fieldtest.core.regression import andrews_lag, effective_n, fit_model
from fieldtest.core.safety import exceedances
from fieldtest.io.vehicles import DEFAULT_DIR, load_vehicle

PULSED = ["PULSE", "CALA", "CALB"]


# --- analytic coefficients --------------------------------------------------------------


def test_paper_vehicle_reproduces_the_papers_C_and_I():
    result = CliRunner().invoke(cli, ["coefficients", str(DEFAULT_DIR / "crh2-paper.toml"), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert doc["C_per_deg"] == pytest.approx(0.1694, rel=0.01)
    assert doc["I_per_ms2"] == pytest.approx(0.0297, rel=0.02)


@pytest.mark.parametrize("name", ["crh2-paper", "crh380a", "manchester-benchmark"])
def test_closed_form_and_static_solve_agree(name):
    v = load_vehicle(DEFAULT_DIR / f"{name}.toml")
    a, b = closed_form(v), static_solve(v)
    for key in ("C_per_deg", "E_per_m", "H_per_ms2", "I_per_ms2", "A", "B"):
        assert getattr(a, key) == pytest.approx(getattr(b, key), rel=1e-10), key


def test_coefficients_text_output():
    result = CliRunner().invoke(cli, ["coefficients", str(DEFAULT_DIR / "crh380a.toml")])
    assert result.exit_code == 0
    assert "P_st = 109.34 kN" in result.output and "static solve" in result.output


# --- statistics on known processes ------------------------------------------------------


def _ar1(n, phi, rng):
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0]
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i] * np.sqrt(1 - phi * phi)
    return x


def test_effective_n_of_white_and_ar1_noise():
    rng = np.random.default_rng(0)
    white = rng.standard_normal(20_000)
    ones = np.ones((20_000, 1))
    assert effective_n(white, andrews_lag(ones, white)) == pytest.approx(20_000, rel=0.1)
    ar = _ar1(20_000, 0.9, rng)
    theory = 20_000 * (1 - 0.9) / (1 + 0.9)
    assert effective_n(ar, andrews_lag(ones, ar)) == pytest.approx(theory, rel=0.35)


def test_effective_n_per_coefficient_matches_the_variance_inflation():
    """x and u AR(1) with ρ = 0.9: the slope's variance is inflated by (1 + ρ²)/(1 − ρ²) ≈ 9.5."""
    rng = np.random.default_rng(3)
    n, rho = 20_000, 0.9
    theory = n * (1 - rho * rho) / (1 + rho * rho)
    got = []
    for _ in range(8):
        cols = {"roll_deg": _ar1(n, rho, rng), "lateral_m": 0.02 * rng.standard_normal(n)}
        D = 0.13 * cols["roll_deg"] + 1.8 * cols["lateral_m"] + 0.01 + 0.05 * _ar1(n, rho, rng)
        got.append(fit_model(MODELS["D3"], cols, D).n_eff["C_per_deg"])
    assert np.median(got) == pytest.approx(theory, rel=0.25)


@pytest.mark.parametrize("chunk", [1 << 18, 1000, 150])
@pytest.mark.parametrize("maxlags", [1, 37, 400])
def test_the_fft_hac_covariance_is_statsmodels_newey_west(maxlags, chunk):
    """The FFT cross-products give statsmodels' S_hac_simple, off-diagonal terms included, whether
    the scores come whole or in chunks (shorter than the lags too)."""
    import statsmodels.api as sm
    from statsmodels.stats.sandwich_covariance import S_hac_simple

    from fieldtest.core.regression import hac_sigma

    rng = np.random.default_rng(7)
    n = 30_000
    X = sm.add_constant(np.column_stack([_ar1(n, 0.99, rng), 0.02 * _ar1(n, 0.95, rng), rng.standard_normal(n)]))
    y = X @ [0.01, 0.13, 1.8, -0.2] + 0.05 * _ar1(n, 0.98, rng)
    scores = X * sm.OLS(y, X).fit().resid[:, None]
    want = S_hac_simple(scores, nlags=maxlags)
    np.testing.assert_allclose(hac_sigma(scores, maxlags, chunk=chunk), want, rtol=1e-10,
                               atol=1e-12 * np.abs(want).max())


def test_hac_intervals_cover_and_ols_ones_do_not():
    """Autocorrelated regressors and errors: the HAC interval is honest, the OLS one too narrow."""
    rng = np.random.default_rng(1)
    covered_hac = covered_ols = 0
    trials = 60
    for _ in range(trials):
        n = 3000
        cols = {"roll_deg": _ar1(n, 0.98, rng), "lateral_m": 0.02 * _ar1(n, 0.98, rng)}
        D = 0.13 * cols["roll_deg"] + 1.8 * cols["lateral_m"] + 0.01 + 0.01 * _ar1(n, 0.98, rng)
        fit = fit_model(MODELS["D3"], cols, D)
        lo, hi = fit.ci95["C_per_deg"]
        covered_hac += lo <= 0.13 <= hi
        lo, hi = fit.ci95_ols["C_per_deg"]
        covered_ols += lo <= 0.13 <= hi
    assert covered_hac / trials > 0.8
    assert covered_ols / trials < 0.6


def test_exceedance_events():
    t = np.arange(0, 10, 0.01)
    D = np.where((t > 2) & (t < 2.5), 0.9, 0.1) + np.where((t > 6) & (t < 6.05), -0.95, 0.0)
    events = exceedances("D", t, D, limit=0.8, position_m=1000 + 50 * t)
    assert [(round(e.start_s, 2), round(e.end_s, 2), e.max) for e in events] == [(2.01, 2.49, 0.9), (6.01, 6.04, -0.85)]
    assert events[0].position_m == pytest.approx(1000 + 50 * 2.01)
    assert len(exceedances("D", t, D, limit=0.8, min_duration_s=0.1)) == 1


# --- simulated runs with known truth ----------------------------------------------------


@pytest.mark.parametrize("run", PULSED)
def test_D3_recovers_the_clean_signal_truth(sim_campaign, run):
    _, truth, results = sim_campaign
    fit, want = results[run]["fits"]["D3"], truth[run]["fits_clean"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        assert fit[key] == pytest.approx(want[key], rel=0.05), key
        lo, hi = fit["ci95"][key]
        assert lo <= want[key] <= hi, key


@pytest.mark.parametrize("run", PULSED)
def test_hac_intervals_are_wider_than_ols(sim_campaign, run):
    fit = sim_campaign[2][run]["fits"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        hac = np.diff(fit["ci95"][key])[0]
        ols = np.diff(fit["ci95_ols"][key])[0]
        assert hac > 2 * ols, key
    assert fit["n_eff"]["C_per_deg"] < fit["n"] / 3 and fit["n_eff_residual"] < fit["n"] / 3


@pytest.mark.parametrize("run", PULSED)
def test_cerr_at_the_peaks_matches_the_truth(sim_campaign, run):
    _, truth, results = sim_campaign
    got = results[run]["peaks"]
    assert len(got) == 3
    for peak in got:
        # the same peak in the truth: the nearest in time (clocks differ by a sample at most)
        twin = min(truth[run]["peaks"], key=lambda p: abs(p["time_s"] - peak["time_s"]))
        if abs(twin["time_s"] - peak["time_s"]) > 0.5:
            continue  # the truth ranks another maximum third; nothing to compare
        assert peak["D"] == pytest.approx(twin["D"], abs=0.02)
        assert abs(peak["cerr_D3"] - twin["cerr_D3"]) < 0.03


def test_case_b_gives_the_same_C_and_E_as_case_a(sim_campaign):
    results = sim_campaign[2]
    a, b = results["CALA"]["fits"]["D3"], results["CALB"]["fits"]["D3"]
    for key in ("C_per_deg", "E_per_m"):
        se = np.hypot(a["se_hac"][key], b["se_hac"][key])
        assert abs(a[key] - b[key]) < 1.96 * se, key
        assert a["ci95"][key][0] <= b[key] <= a["ci95"][key][1] or b["ci95"][key][0] <= a[key] <= b["ci95"][key][1]


def test_models_without_their_signals_are_skipped(tmp_path):
    from synth import write_simple_run

    from fieldtest.runner.run import process_run

    run = write_simple_run(tmp_path / "raw" / "R1", "csv", duration_s=60.0)
    outcome = process_run(run, tmp_path / "out")
    assert outcome.ok, outcome.errors
    results = json.loads((tmp_path / "out" / "R1" / "results.json").read_text())
    assert set(results["fits"]) == {"D3"}
    assert any("D2 skipped: no ay_bogie_mps2" in w for w in results["warnings"])
    assert results["fits"]["D3"]["C_per_deg"] == pytest.approx(0.13, rel=0.01)
    assert results["fits"]["D3"]["E_per_m"] == pytest.approx(1.8, rel=0.05)
    assert results["analytic"]["C_per_deg"] == pytest.approx(0.1692, rel=1e-3)  # run.toml names crh2-paper


def test_xcorr_runs_warn_that_their_coefficients_absorb_the_lead(sim_campaign):
    results = sim_campaign[2]
    assert any("not by a pulse" in w for w in results["XCORR"]["warnings"])
    assert not any("not by a pulse" in w for w in results["PULSE"]["warnings"])


# --- campaign and monitoring ------------------------------------------------------------


def test_campaign_pools_pulse_synced_runs(sim_campaign):
    out, _, results = sim_campaign
    doc = json.loads((out / "campaign.json").read_text())
    assert [r["run_id"] for r in doc["runs"]] == sorted(results)
    assert doc["pooled"]["D3"]["runs"] == sorted(PULSED)
    assert set(doc["excluded_from_pooling"]) == {"XCORR", "LEFT"}
    c = doc["pooled"]["D3"]["C_per_deg"]
    assert c["ci95"][0] < c["estimate"] < c["ci95"][1]
    assert isinstance(doc["runs_agree"]["D3"], bool)
    coef = json.loads((out / "coefficients.json").read_text())
    assert coef["schema"] == "fieldtest.coefficients/1"
    assert coef["C_per_deg"] == c["estimate"]
    assert coef["prediction_interval"]["q025"] < 0 < coef["prediction_interval"]["q975"]


def test_predict_flags_the_same_exceedances_as_the_wheelset(sim_campaign, tmp_path):
    out, truth, results = sim_campaign
    raw = out.parent / "raw"
    service = tmp_path / "service" / "PULSE"
    shutil.copytree(raw / "PULSE", service)
    doc = tomllib.loads((service / "run.toml").read_text())
    (service / doc["sources"]["wheelset"]["file"]).unlink()
    del doc["sources"]["wheelset"]  # a service train: posture only
    (service / "run.toml").write_text(tomli_w.dumps(doc))
    level = round(0.8 * results["PULSE"]["safety"]["D_max"], 2)  # a level this run crosses several times
    result = CliRunner().invoke(cli, ["predict", str(service.parent), "--coefficients", str(out / "coefficients.json"),
                                      "--out", str(tmp_path / "pred"), "--limit", str(level),
                                      "--warning-level", str(round(0.75 * level, 2))])
    assert result.exit_code == 0, result.output
    pred = json.loads((tmp_path / "pred" / "PULSE" / "results.json").read_text())["prediction"]
    assert pred["band"].startswith("level-dependent") and pred["lag_s"] > 0  # D̂ lags D
    assert pred["exceedances"] and all(0.0 <= e["p_exceed"] <= 1.0 for e in pred["exceedances"])
    coefficients = json.loads((out / "coefficients.json").read_text())
    assert coefficients["coverage_at_peaks"]["peaks"] >= 3 and coefficients["prediction_band"]["q975"]
    sync = results["PULSE"]["sync"]
    to_w = lambda t: sync["offset_s"] + (1 + sync["drift_ppm"] * 1e-6) * t  # noqa: E731
    flagged = [(to_w(e["start_s"]), to_w(e["end_s"]), abs(e["max"])) for e in pred["exceedances"]]
    # the wheelset-based events at the same level, from the calibration run's filtered D
    from fieldtest.io.tables import read_table

    cols, _ = read_table(out / "PULSE" / "filter" / "filtered.parquet")
    measured = [(e.start_s, e.end_s, abs(e.max)) for e in exceedances(
        "D", cols["time_s"], cols["D"], limit=level, valid=cols["valid"].astype(bool))]
    # An event whose peak grazes the level by less than the prediction interval may be seen
    # by one and not the other; every clear event must be in both, its edges within a second.
    pi = pred["prediction_interval"]
    clear = level + max(abs(pi["q025"]), abs(pi["q975"]))
    assert sum(m > clear for *_, m in measured) >= 2
    for mine, theirs in ((measured, flagged), (flagged, measured)):
        for a, b, peak in mine:
            if peak > clear:
                assert any(abs(a - c) < 1.0 and abs(b - d) < 1.0 for c, d, _ in theirs), (a, b, theirs)


def test_predict_rejects_a_file_that_is_not_coefficients(tmp_path):
    from synth import write_simple_run

    run = write_simple_run(tmp_path / "raw" / "R1", "csv", duration_s=10.0)
    bad = tmp_path / "c.json"
    bad.write_text('{"schema": "something/else"}')
    result = CliRunner().invoke(cli, ["predict", str(run), "--coefficients", str(bad), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "is not a fieldtest coefficients file" in result.output


def test_predict_warns_on_disagreeing_coefficients_and_strict_refuses(sim_campaign, tmp_path):
    from synth import write_simple_run

    out, _, _ = sim_campaign
    doc = json.loads((out / "coefficients.json").read_text())
    assert set(doc["agreement"]) == {"C_per_deg", "E_per_m", "j"}
    doc["runs_agree"] = False
    doc["agreement"]["C_per_deg"].update(agree=False, p_homogeneity=0.003, i2=0.85)
    coefficients = tmp_path / "disagree.json"
    coefficients.write_text(json.dumps(doc))
    run = write_simple_run(tmp_path / "raw" / "R1", "csv", duration_s=20.0)
    result = CliRunner().invoke(cli, ["predict", str(run), "--coefficients", str(coefficients),
                                      "--out", str(tmp_path / "o")])
    assert result.exit_code == 0, result.output
    assert "fieldtest predict: warning: the coefficients come from calibration runs that disagree" in result.output
    warnings = json.loads((tmp_path / "o" / "R1" / "results.json").read_text())["warnings"]
    assert any("calibration runs that disagree on C_per_deg (p = 0.003, I² = 85%)" in w for w in warnings), warnings
    strict = CliRunner().invoke(cli, ["predict", str(run), "--coefficients", str(coefficients),
                                      "--out", str(tmp_path / "o2"), "--strict"])
    assert strict.exit_code == 1
    assert "refused (--strict)" in strict.output and not (tmp_path / "o2").exists()


def test_the_anti_roll_bar_enters_the_analytic_coefficients():
    from fieldtest.core.analytic import closed_form, static_solve

    bench = load_vehicle(DEFAULT_DIR / "manchester-benchmark.toml")
    assert bench.secondary.anti_roll_bar_Nm_per_rad > 0
    without = bench.model_copy(update={"secondary": bench.secondary.model_copy(update={"anti_roll_bar_Nm_per_rad": 0.0})})
    assert closed_form(bench).C_per_deg == pytest.approx(0.140, abs=0.001)
    assert closed_form(without).C_per_deg == pytest.approx(0.078, abs=0.001)
    for v in (bench, without):
        a, b = closed_form(v), static_solve(v)
        for key in ("C_per_deg", "E_per_m", "H_per_ms2"):
            assert getattr(a, key) == pytest.approx(getattr(b, key), rel=1e-10)


@pytest.mark.parametrize("run", PULSED)
def test_a_pulse_synced_run_reports_what_xcorr_sync_would_do(sim_campaign, run):
    res = sim_campaign[2][run]
    effect = res["sync_effect"]
    assert effect["lag_s"] == res["sync"]["physical_lag_s"]
    assert effect["lag_s"] < 0  # the suspension makes D lead the posture
    assert abs(effect["C_change"]) > 1e-3 and abs(effect["E_change"]) > 1e-3  # a real refit, not a copy
    assert effect["C_change"] == pytest.approx(effect["C_per_deg_xcorr"] / res["fits"]["D3"]["C_per_deg"] - 1)
    assert any("would change by" in n for n in res["notes"])
    assert not any("about 0.1 s" in w for w in res["warnings"])


# --- the clock offset's uncertainty in the intervals ------------------------------------


def _moved_posture(seed: int = 3):
    """Roll and lateral of a broadband motion as exact functions of time, and D on the wheelset clock."""
    rng = np.random.default_rng(seed)
    freqs, phases = rng.uniform(0.2, 1.5, 12), rng.uniform(0, 2 * np.pi, (2, 12))
    roll = lambda t: np.sin(2 * np.pi * freqs * t[:, None] + phases[0]).sum(1)  # noqa: E731
    lat = lambda t: 0.01 * np.sin(2 * np.pi * freqs * t[:, None] + phases[1]).sum(1)  # noqa: E731
    t = np.arange(0, 200, 1 / 260)  # np.gradient at the full rate, as the fit stage takes it
    D = 0.13 * roll(t) + 1.8 * lat(t) + 0.05 + 0.01 * rng.standard_normal(t.size)
    return roll, lat, t, D


def test_clock_sensitivity_is_the_change_of_a_refit_with_the_posture_moved():
    from fieldtest.core.models import least_squares
    from fieldtest.core.regression import clock_sensitivity

    roll, lat, t, D = _moved_posture()
    spec = MODELS["D3"]
    h = 1e-3  # a larger offset by h puts the posture of t − h at wheelset time t

    def refit(shift):
        return least_squares(spec, {"roll_deg": roll(t - shift), "lateral_m": lat(t - shift)}, D)

    want = {k: (refit(h)[k] - refit(-h)[k]) / (2 * h) for k in spec.names}
    cols = {"roll_deg": roll(t), "lateral_m": lat(t),
            "d roll": np.gradient(roll(t), t), "d lat": np.gradient(lat(t), t)}
    got = clock_sensitivity(spec, lambda: iter([(cols, D)]), least_squares(spec, cols, D),
                            {"roll_deg": "d roll", "lateral_m": "d lat"})
    for k in ("C_per_deg", "E_per_m"):
        assert got[k] == pytest.approx(want[k], rel=2e-3), k
    assert abs(want["E_per_m"]) > 1.0  # E does move with the clock: a 10 ms error is > 1 % of it


def test_the_clock_offsets_standard_error_widens_the_intervals_in_quadrature():
    from scipy import stats

    roll, lat, t, D = _moved_posture()
    fit = fit_model(MODELS["D3"], {"roll_deg": roll(t), "lateral_m": lat(t)}, D)
    sens = {"C_per_deg": -0.5, "E_per_m": 40.0, "j": 0.0}
    unknown = fit.with_clock(sens, None)
    assert unknown.ci95 == fit.ci95 and unknown.se_clock is None and unknown.clock_sensitivity == sens
    halves = {}
    for dof in (None, 4):
        wide = fit.with_clock(sens, 2e-3, dof)
        for k in ("C_per_deg", "E_per_m"):
            se_clock = abs(sens[k]) * 2e-3
            assert wide.se_clock[k] == pytest.approx(se_clock)
            total = np.hypot(fit.se[k], se_clock)
            assert wide.se_total[k] == pytest.approx(total)
            # Welch–Satterthwaite: the t quantile of the sum, from each part's degrees of freedom
            nu_hac = fit.n_eff[k] - 3
            nu = total**4 / (fit.se[k] ** 4 / nu_hac + se_clock**4 / (np.inf if dof is None else dof))
            half = np.diff(wide.ci95[k])[0] / 2
            assert half == pytest.approx(stats.t.isf(0.025, nu) * total, rel=1e-12)
            assert np.mean(wide.ci95[k]) == pytest.approx(fit.coefficients[k], rel=1e-12)
            halves[dof, k] = half
        assert wide.ci95["j"] == pytest.approx(fit.ci95["j"], rel=1e-12)  # a coefficient the clock does not move
    assert halves[4, "E_per_m"] > halves[None, "E_per_m"]  # an offset from few windows widens more
    hac_half = np.diff(fit.ci95["E_per_m"])[0] / 2
    assert wide.widening()["E_per_m"] == pytest.approx(halves[4, "E_per_m"] / hac_half - 1, rel=1e-12)
    assert fit.widening()["E_per_m"] == pytest.approx(0.0, abs=1e-12)


def test_runs_carry_the_clock_in_their_intervals_and_the_campaign_pools_it(sim_campaign):
    out, _, results = sim_campaign
    pulse = results["PULSE"]
    f = pulse["fits"]["D3"]
    assert pulse["sync"]["offset_se_s"] is not None and 0 < pulse["sync"]["offset_se_s"] < 1e-3
    for k in ("C_per_deg", "E_per_m"):
        assert f["se_clock"][k] == pytest.approx(abs(f["clock_sensitivity_per_s"][k]) * pulse["sync"]["offset_se_s"])
        assert f["se"][k] == pytest.approx(np.hypot(f["se_hac"][k], f["se_clock"][k]))
    assert any("clock offset's standard error" in n for n in pulse["notes"])
    # the one-minute XCORR run is too short for drift windows; shorter windows measure its clock
    xcorr = results["XCORR"]["fits"]["D3"]
    assert results["XCORR"]["sync"]["offset_se_s"] > pulse["sync"]["offset_se_s"]
    assert xcorr["se_clock"]["E_per_m"] / xcorr["se_hac"]["E_per_m"] > f["se_clock"]["E_per_m"] / f["se_hac"]["E_per_m"]
    doc = json.loads((out / "campaign.json").read_text())
    row = next(r for r in doc["runs"] if r["run_id"] == "PULSE")
    assert row["fits"]["D3"]["se"] == f["se"]
    import fieldtest

    table = fieldtest.open(out)["XCORR"].fits
    assert table.loc[("D3", "E_per_m"), "se_clock"] == xcorr["se_clock"]["E_per_m"]
    assert table.loc[("D3", "E_per_m"), "se"] == xcorr["se"]["E_per_m"]


def test_a_clock_whose_uncertainty_is_unknown_is_said_with_what_10_ms_would_do():
    from fieldtest.stages.fit import clock_note

    roll, lat, t, D = _moved_posture()
    fit = fit_model(MODELS["D3"], {"roll_deg": roll(t), "lateral_m": lat(t)}, D)
    sens = {"C_per_deg": -0.13, "E_per_m": 36.0, "j": 0.0}
    text, warn = clock_note(fit.with_clock(sens, None), {"method": "xcorr", "offset_s": 1.0, "offset_se_s": None})
    assert warn
    assert text.startswith("the clock offset's uncertainty is not measured (fewer than three correlation windows "
                           "along the record line up with D): the intervals leave it out")
    e = fit.coefficients["E_per_m"]
    assert f"E by {0.01 * 36.0 / e:+.1%}" in text
    text, warn = clock_note(fit.with_clock(sens, 1e-5), {"method": "pulse", "offset_se_s": 1e-5})
    assert not warn and "standard error (0.01 ms) is in the intervals" in text
    # a clock that more than doubles E's interval is a warning, and says what fixes it
    text, warn = clock_note(fit.with_clock(sens, 1e-3), {"method": "xcorr", "offset_se_s": 1e-3})
    assert warn and "standard error (1 ms) is in the intervals" in text and "a shared sync pulse" in text
    text, _ = clock_note(fit.with_clock(sens, 1.0), {"method": "start", "offset_se_s": 1.0})
    assert "standard error (1 s) is in the intervals" in text


def test_on_nearly_periodic_motion_the_clock_widens_the_intervals_and_warns():
    """A pure sway: cross-correlation cannot pin the offset within the period, and C and E land
    far off while HAC alone claims them to a fraction of a per cent. The windows' disagreement
    widens the intervals many times over and the clock note becomes a warning. (A first-order
    propagation cannot stretch to an error of a good part of the period: the interval is
    wide, not right; the ambiguity warning says why.)"""
    from fieldtest.core.dsp import lowpass
    from fieldtest.core.regression import clock_sensitivity
    from fieldtest.core.xcorr import sync_by_xcorr
    from fieldtest.stages.fit import clock_note

    fs, rng = 260.0, np.random.default_rng(1)
    t = np.arange(int(300 * fs)) / fs

    def sway(t, phase):
        return np.sin(2 * np.pi * 0.6 * t + phase) * (1 + 0.1 * np.sin(2 * np.pi * 0.01 * t))

    D = 0.13 * sway(t, 0.0) + 1.8 * 0.01 * sway(t, 1.2) + 0.05 + 0.005 * rng.standard_normal(t.size)
    t_p = np.arange(int(295 * fs)) / fs
    logged = {"roll_deg": sway(2.6 + t_p, 0.0), "lateral_m": 0.01 * sway(2.6 + t_p, 1.2)}
    clock = sync_by_xcorr(t, D, t_p, logged, coarse_offset_s=2.9, search_s=10.0, sfreq_hz=fs)
    assert any("ambiguous" in w for w in clock.warnings)
    back = clock.offset_s + (1 + clock.drift_ppm * 1e-6) * t_p  # each posture sample on the wheelset clock
    ok = (t >= back[0]) & (t <= back[-1])
    f = {k: lowpass(np.interp(t[ok], back, v), sfreq_hz=fs, cutoff_hz=2.0)[::10] for k, v in logged.items()}
    rates = {f"d {k}": np.gradient(v, 10 / fs) for k, v in f.items()}
    y = lowpass(D[ok], sfreq_hz=fs, cutoff_hz=2.0)[::10]
    fit = fit_model(MODELS["D3"], f, y)
    sens = clock_sensitivity(MODELS["D3"], lambda: iter([({**f, **rates}, y)]), fit.coefficients,
                             {k: f"d {k}" for k in f})
    wide = fit.with_clock(sens, clock.offset_se_s, clock.offset_se_dof)
    lo, hi = fit.ci95["E_per_m"]
    assert not lo <= 1.8 <= hi  # HAC alone: confidently wrong
    assert wide.widening()["E_per_m"] > 10.0
    text, warn = clock_note(wide, clock.to_dict())
    assert warn and "decides these coefficients more than the data do" in text
