"""The documents fieldtest writes, as pydantic models: results.json and coefficients.json.

These models describe what :func:`fieldtest.io.results.build_results` and the campaign stage
write, field by field, with the meaning and unit of each. They are the source of the JSON
Schemas that ``fieldtest schema`` prints and that docs/schemas/ holds, and the tests
validate real outputs against them, so the description cannot drift from the files.
Any number that could not be computed is null.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

#: The files ``fieldtest schema`` describes.
SCHEMA_NAMES = ("run-toml", "vehicle", "results", "coefficients")

Number = float | None
Interval = tuple[Number, Number]


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RunError(_Doc):
    stage: str = Field(description="the stage that failed (config, ingest, sync, filter, spectrum, fit, report, "
                                   "predict, worker)")
    message: str = Field(description="one line: the file, source, column or key, the value, and what would fix it")


class Sync(_Doc):
    method: Literal["shared", "pulse", "xcorr", "start"] = Field(
        description="what fixed the clocks: one acquisition system's own clock (shared), a sync pulse both "
                    "recorded, cross-correlation of D with posture, or the start stamps")
    offset_s: Number = Field(description="s; t_wheelset = offset_s + (1 + drift_ppm·1e-6)·t_posture")
    offset_se_s: Number = Field(None, description="s; standard error of that map at the middle of what it rests on "
                                                  "(the matched pulse edges, or the correlation windows; for the "
                                                  "start stamps, sync.start_se_s; 0 on one clock); null when too few "
                                                  "correlation windows line up with D to measure it")
    offset_se_dof: int | None = Field(None, description="degrees of freedom of offset_se_s (matched edges or "
                                                        "windows, less what their line or mean used)")
    drift_ppm: Number = Field(description="ppm; rate difference of the posture clock against the wheelset clock")
    quality: Number = Field(description="1: one clock, pulse edges fitted exactly, a perfect correlation, or start "
                                        "stamps on a common time far within 1 ms; 0: no confidence (start stamps set "
                                        "by hand: 0.1)")
    physical_lag_s: Number = Field(None, description="s; on true time only (one clock, a pulse, or start stamps "
                                                     "good to 1 ms): lag of D behind roll (negative: D leads)")


class SpectralPeak(_Doc):
    freq_hz: Number = Field(description="Hz")
    amplitude: Number = Field(description="single-sided amplitude, in the signal's unit")


class Spectrum(_Doc):
    dominant_hz: Number = Field(description="Hz; the peak of a resonance on a power-law background fitted to a "
                                            "Welch-averaged PSD around its highest interior maximum inside "
                                            "band_hz (a parabola between bins where the fit fails)")
    uncertainty_hz: Number = Field(description="Hz; 95 % half-width of dominant_hz (delete-a-group jackknife over "
                                               "the segments, t quantile; at least w/(2√n_segments)·1.96 and half "
                                               "a bin)")
    damping_ratio: Number = Field(None, description="1; the fitted resonance's damping ratio ζ; null where the "
                                                    "parabola was used")
    half_power_width_hz: Number = Field(description="Hz; width of the peak at half its power; null when the "
                                                    "spectrum does not fall to half power inside the band")
    amplitude: Number = Field(description="the single-sided amplitude spectrum's peak there, in the signal's unit "
                                          "(deg, m, 1, m/s²)")
    resolution_hz: Number = Field(description="Hz; the Welch segments' bin width")
    band_hz: Interval = Field(description="Hz; the band searched")
    at_band_edge: bool = Field(description="the band's highest value is at its edge: the true peak may lie outside")
    clear_peak: bool = Field(description="the peak is at least twice the band's median and falls to half power "
                                         "on both sides inside the band")
    n_segments: int = Field(description="Welch segments averaged")
    amplitude_spectrum: str = Field(description="what the amplitude spectrum is: 'whole record', or, for a record "
                                                "longer than spectrum.whole_record_max_s, the mean over how many "
                                                "segments of how long")
    next_peaks: list[SpectralPeak] = Field(description="the next highest peaks in the band, highest first")


class Fit(_Doc):
    """One regression model. Coefficients carry their units in their names."""

    C_per_deg: Number = Field(None, description="1/deg; D per degree of car-body roll")
    E_per_m: Number = Field(None, description="1/m; D per metre of lateral displacement of the car-body's centre")
    H_per_ms2: Number = Field(None, description="1/(m/s²); D per bogie lateral acceleration (D2, D1)")
    I_per_ms2: Number = Field(None, description="1/(m/s²); D per wheelset lateral acceleration (D1)")
    j: Number = Field(description="1; the intercept")
    r2: Number = Field(description="1; coefficient of determination on the fitted samples")
    rmse: Number = Field(description="1; root-mean-square residual of D")
    n: int = Field(description="samples fitted (after decimation to fit.fit_rate_hz)")
    n_eff: dict[str, Number] = Field(description="each coefficient's effective sample size n·(se_OLS/se_HAC)²: "
                                                 "the independent samples its HAC variance is worth")
    n_eff_residual: Number = Field(description="effective number of independent samples of the residual")
    ci95: dict[str, Interval] = Field(description="95 % intervals from the HAC (Newey–West) standard errors, "
                                                  "widened by the clock offset's uncertainty (se), with t quantiles "
                                                  "on each coefficient's n_eff; the ones to quote")
    ci95_ols: dict[str, Interval] = Field(description="95 % intervals that assume independent residuals (too narrow "
                                                      "for autocorrelated series; for comparison)")
    se_hac: dict[str, Number] = Field(description="HAC standard error of each coefficient, in its unit")
    se_clock: dict[str, Number] | None = Field(None, description="the standard error the clock offset's own "
                                               "uncertainty gives each coefficient: |clock_sensitivity_per_s|·"
                                               "sync.offset_se_s; null when that is not known")
    se: dict[str, Number] = Field(None, description="the standard error each ci95 rests on: se_hac and se_clock in "
                                                    "quadrature; the one the campaign pools")
    clock_sensitivity_per_s: dict[str, Number] | None = Field(None, description="how far each coefficient moves "
                                                              "per second the clock offset grows (posture moved "
                                                              "later against D), in its unit per s")
    hac_maxlags: int = Field(description="lags of the HAC estimate (Andrews 1991 automatic bandwidth)")
    residual_q025_q975: Interval = Field(description="1; 2.5 % and 97.5 % quantiles of the residual D − D_i")


class SyncEffect(_Doc):
    """On a run on true time (one clock, a pulse, or start stamps good to 1 ms): what cross-correlation would do."""

    lag_s: Number = Field(description="s; the measured lag of D behind the posture (negative: D leads)")
    C_per_deg_xcorr: Number = Field(description="1/deg; C refitted with the posture moved by that lag")
    E_per_m_xcorr: Number = Field(description="1/m; E refitted likewise")
    r2: Number = Field(description="1; D3's r² on the clocks on true time")
    r2_xcorr: Number = Field(description="1; its r² with the posture moved by the lag")
    C_change: Number = Field(description="1; C_per_deg_xcorr / C_per_deg − 1")
    E_change: Number = Field(description="1; E_per_m_xcorr / E_per_m − 1")


class Analytic(_Doc):
    C_per_deg: Number = Field(description="1/deg; C from the vehicle's parameters (Eq. 17)")
    E_per_m: Number = Field(description="1/m; E from the bogie's equilibrium")
    H_per_ms2: Number = Field(description="1/(m/s²)")
    I_per_ms2: Number = Field(description="1/(m/s²)")
    P_st_N: Number = Field(description="N; the static wheelset load the coefficients are divided by")
    A_N: Number = Field(description="N; the roll-stiffness term of C and E")
    B_kg_m: Number = Field(description="kg·m; the bogie inertia term of H")


class Peak(_Doc):
    time_s: Number = Field(description="s on the wheelset clock")
    D: Number = Field(description="1; the measured overturning coefficient (low-passed)")
    D3: Number = Field(None, description="1; D3's prediction at that time")
    cerr_D3: Number = Field(None, description="1; (D3 − D) / D")
    D2: Number = Field(None, description="1")
    cerr_D2: Number = Field(None, description="1; (D2 − D) / D")
    D1: Number = Field(None, description="1")
    cerr_D1: Number = Field(None, description="1; (D1 − D) / D")


class Exceedance(_Doc):
    index: str = Field(description="D, derailment, unloading (or D_hat in a prediction)")
    start_s: Number = Field(description="s; first sample above the limit")
    end_s: Number = Field(description="s; last sample above the limit")
    max: Number = Field(description="1; the extreme inside, with its sign")
    position_m: Number = Field(None, description="m along the line at the extreme, when the run logs position")
    p_exceed: Number = Field(None, description="prediction only: the probability that D itself exceeds the limit at "
                                               "the stretch's extreme, from the calibration residuals at that level")


class Limits(_Doc):
    D: float = Field(description="1; overturning coefficient limit")
    derailment: float = Field(description="1; Q/P limit")
    unloading: float = Field(description="1; wheel unloading rate limit")


class Safety(_Doc):
    D_max: Number = Field(description="1; largest |D| (sign kept)")
    derailment_max: Number = Field(description="1; largest Q/P on either wheel")
    unloading_max: Number = Field(description="1; largest wheel unloading rate")
    limits: Limits = Field(description="the limits the exceedances are judged against")
    exceedances: list[Exceedance] = Field(description="stretches above a limit, in time order")


class PredictionInterval(_Doc):
    q025: Number = Field(description="1; added to D̂ for the lower edge of the band")
    q975: Number = Field(description="1; added to D̂ for the upper edge")


class Prediction(_Doc):
    """`fieldtest predict` only: D̂ from posture alone."""

    model: str = Field(description="the model applied (D3)")
    coefficients: dict[str, float] = Field(description="the coefficients applied, by name with unit")
    prediction_interval: PredictionInterval = Field(description="the band added to D̂")
    clock: Literal["posture"] = Field(description="times are seconds on the posture clock")
    band: str = Field(description="how the band around D̂ was made: level-dependent, or constant (older "
                                  "coefficients.json)")
    lag_s: Number = Field(description="s; how far D̂ lags D (the posture follows the wheel forces), from the "
                                      "calibration's runs on true time; null when none was on it")
    D_hat_max: Number = Field(description="1; largest |D̂|")
    warning_level: float = Field(description="1")
    limit: float = Field(description="1")
    warnings: list[Exceedance] = Field(description="stretches where |D̂| exceeds the warning level")
    exceedances: list[Exceedance] = Field(description="stretches where |D̂| exceeds the limit")
    valid_fraction: Number = Field(description="1; share of grid samples where D̂ is defined")


class Provenance(_Doc):
    fieldtest_version: str = Field(description="the fieldtest that wrote the file")
    inputs: dict[str, str] = Field(description="raw file (relative to the run folder) → sha256:<hex>")
    params: dict[str, dict] = Field(description="stage → the parameters it ran with")
    stages: dict[str, int | None] = Field(description="stage → its version")
    libraries: dict[str, str] = Field(description="library → version, for the numerical libraries")


class Results(_Doc):
    """``OUT/<run_id>/results.json``: everything a run produced, or why it failed."""

    schema_: Literal["fieldtest.results/1"] = Field(alias="schema", description="the format and its version")
    run_id: str = Field(description="run.toml's run_id, else the run folder's name")
    status: Literal["ok", "failed", "running"] = Field(
        description="failed when any stage failed (errors says why); running while a re-run is under way, or "
                    "after one was cut short: the numbers then describe the outputs before it")
    running_since_stage: str | None = Field(None, description="with status running: the first stage re-run")
    errors: list[RunError] = Field(description="empty when the run is ok")
    warnings: list[str] = Field(description="problems worth a look that did not stop the run, one line each")
    notes: list[str] = Field([], description="information that is no problem (a step skipped by choice)")
    sync: Sync | None = Field(description="how the posture clock maps onto the wheelset clock; null before sync ran")
    spectra: dict[str, Spectrum | None] = Field(
        description="roll, lateral, D, ay_bogie, ay_wheelset → their dominant frequency; null when not logged")
    fits: dict[str, Fit] = Field(description="D3 (C, E, j), D2 (+ H, needs ay_bogie), D1 (+ I, needs ay_wheelset)")
    analytic: Analytic | None = Field(description="null when the run names no vehicle")
    peaks: list[Peak] = Field(description="the largest maxima of |D| (fit.n_peaks), with each model's CerrD")
    safety: Safety | None = Field(description="maxima and exceedances of the safety indices; null before fit ran")
    prediction: Prediction | None = Field(None, description="fieldtest predict only")
    sync_effect: SyncEffect | None = Field(None, description="runs on true time only: the effect cross-correlation "
                                                             "sync would have had on C and E")
    provenance: Provenance = Field(description="what produced these numbers")


class Agreement(_Doc):
    agree: bool | None = Field(description="Cochran's Q finds no difference between the runs (p ≥ 0.05); "
                                           "null with one run")
    p_homogeneity: Number = Field(description="p-value of Cochran's Q")
    i2: Number = Field(description="1; share of the spread between runs that is real, not noise (I²)")
    tau2: Number = Field(description="between-run variance of the coefficient, in its unit squared")


class PredictionBand(_Doc):
    abs_D_hat_edges: list[Number] = Field(description="1; bin edges of |D̂| (the last is +infinity in use; JSON null)")
    q025: list[float] = Field(description="1; 2.5 % quantile of D − D̂ in each bin")
    q975: list[float] = Field(description="1; 97.5 % quantile of D − D̂ in each bin")
    residuals: list[list[float]] = Field(description="1; up to 400 residuals of each bin, for exceedance "
                                                     "probabilities")


class PeakCoverage(_Doc):
    share: Number = Field(description="1; share of the peaks where D lies inside the band")
    peaks: int = Field(description="peaks checked (the largest three of each calibration run)")


class CoefficientProvenance(_Doc):
    fieldtest_version: str = Field(description="the fieldtest that wrote the file")
    generated: str = Field(description="UTC time the file was written (ISO 8601)")


class Coefficients(_Doc):
    """``OUT/coefficients.json``: the campaign's pooled D3 coefficients, for `fieldtest predict`."""

    schema_: Literal["fieldtest.coefficients/1"] = Field(alias="schema", description="the format and its version")
    model: Literal["D3"] = Field(description="the model the coefficients belong to")
    C_per_deg: float = Field(description="1/deg; pooled over the calibration runs (random effects)")
    E_per_m: float = Field(description="1/m")
    j: float = Field(description="1")
    ci95: dict[str, Interval] = Field(description="95 % intervals of the pooled coefficients")
    prediction_interval: PredictionInterval = Field(
        description="2.5 % and 97.5 % quantiles of the residuals the pooled D3 leaves on the calibration runs")
    residual_sd: float = Field(description="1; their standard deviation")
    se: dict[str, float] = Field(description="standard errors of the pooled coefficients (HKSJ)")
    prediction_band: PredictionBand = Field(description="the level-dependent band fieldtest predict uses")
    coverage_at_peaks: PeakCoverage = Field(description="the band's coverage of D at the calibration runs' "
                                                        "largest peaks (in sample)")
    lag_s: Number = Field(description="s; how far D̂ lags D, from the calibration runs on true time")
    runs_agree: bool | None = Field(description="whether the runs' slopes (C, E) agree within their intervals "
                                                "(Cochran's Q, p ≥ 0.05); null with one run")
    agreement: dict[str, Agreement] = Field(description="coefficient → how well the runs agree on it")
    filter: dict[str, float] = Field(description="cutoff_hz: the low-pass the coefficients were fitted after, Hz")
    calibration_runs: list[str] = Field(description="run ids of the runs pooled")
    provenance: CoefficientProvenance = Field(description="what produced these numbers")


def json_schema(name: str) -> dict:
    """The JSON Schema of one of fieldtest's files: ``run-toml``, ``vehicle``, ``results`` or ``coefficients``.

    Raises
    ------
    KeyError
        For another name.
    """
    from fieldtest.core.vehicle import Vehicle
    from fieldtest.io.runconfig import RunConfig

    models = dict(zip(SCHEMA_NAMES, (RunConfig, Vehicle, Results, Coefficients), strict=True))
    schema = models[name].model_json_schema(by_alias=True)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
