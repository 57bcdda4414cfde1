"""Parameters of every stage, validated. Each stage reads only its own section."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class IngestParams(_Section):
    nominal_rate_hz: float = Field(260.0, gt=0, description="rate both systems were set to")
    rate_tolerance: float = Field(0.01, gt=0, description="relative deviation of the measured rate that warns")
    gap_factor: float = Field(1.5, gt=1, description="a step this many times the median step is a gap")
    only: tuple[str, ...] | None = Field(None, description="ingest only these sources (predict: posture)")
    plausibility: Literal["error", "warn"] = Field(
        "error", description="values implausible for their signal (raw counts, a unit off by 1000) fail the run, or warn")


class SyncParams(_Section):
    method: Literal["auto", "shared", "pulse", "xcorr", "start"] = Field(
        "auto", description="how the clocks are aligned: auto (one clock when both sources read one file, else the "
                            "pulse, else cross-correlation, else the start stamps), or only the one named; start for "
                            "systems that share GPS or PTP time, shared for two files one system wrote on one clock")
    start_se_s: float = Field(1.0, gt=0, description="standard error of the start stamps' offset (s): 1 for clocks set "
                                                     "by hand; what the common time source gives for GPS or PTP")
    grid_rate_hz: float = Field(260.0, gt=0, description="rate of the common grid on the wheelset clock")
    search_s: float = Field(10.0, gt=0, description="cross-correlation and pulse search window around the start-stamp offset")
    xcorr_window_s: float = Field(30.0, gt=1, description="window length for the drift from cross-correlation")
    max_drift_ppm: float = Field(200.0, gt=0)
    max_gap_samples: int = Field(3, ge=1, description="longest gap (in samples) that may be interpolated across")
    despike_half_window: int = Field(5, ge=1, description="Hampel filter half-window (samples)")
    despike_n_sigma: float = Field(6.0, gt=0)
    despike_min_deg: float = Field(0.5, ge=0, description="smallest deviation of an angle that counts as a spike")
    despike_min_m: float = Field(0.02, ge=0, description="smallest deviation of a length that counts as a spike")
    min_load_fraction: float = Field(0.05, gt=0, lt=1, description="D is undefined where P_L + P_W is below this share of its median")


class FilterParams(_Section):
    cutoff_hz: float = Field(2.0, gt=0, description="zero-phase low-pass of D, the indices, roll and lateral")
    accel_cutoff_hz: float = Field(1.0, gt=0, description="zero-phase low-pass of the accelerations (the paper)")
    order: int = Field(4, ge=1, le=10, description="Butterworth order of each pass")
    edge_s: float = Field(0.5, ge=0, description="trimmed at both ends of every valid stretch")


class SpectrumParams(_Section):
    band_hz: tuple[float, float] = Field((0.2, 5.0), description="search band of the dominant frequency")
    n_next: int = Field(3, ge=0, description="further peaks reported")
    welch_segment_s: float = Field(60.0, gt=0, description="segments of the stored Welch PSDs")
    peak_segment_s: float = Field(20.0, gt=0, description="segments of the Welch average the dominant frequency "
                                                          "is read from (bins of 1/peak_segment_s)")
    store_fmax_hz: float = Field(30.0, gt=0, description="amplitude spectra are stored up to this frequency")
    whole_record_max_s: float = Field(7200.0, gt=0, description="records up to this long get the amplitude "
                                      "spectrum of the whole record; longer ones the mean over amplitude_segment_s "
                                      "segments")
    amplitude_segment_s: float = Field(600.0, gt=0, description="segments averaged for the amplitude spectrum of "
                                       "a record longer than whole_record_max_s")


class FitParams(_Section):
    fit_rate_hz: float = Field(26.0, gt=0, description="the low-passed series is decimated to this rate for fitting")
    n_peaks: int = Field(3, ge=1, description="largest maxima of |D| reported with CerrD")
    peak_separation_s: float = Field(3.0, ge=0)
    limit_D: float = Field(0.8, gt=0, description="overturning coefficient limit (GB 5599-85)")
    limit_derailment: float = Field(0.8, gt=0, description="Q/P limit")
    limit_unloading: float = Field(0.65, gt=0, description="wheel unloading rate limit (GB 5599-85)")
    min_duration_s: float = Field(0.0, ge=0, description="shorter exceedances are not reported")


class ReportParams(_Section):
    pdf: bool = Field(True, description="also write report.pdf (typeset by Typst)")


class PredictParams(_Section):
    coefficients: dict = Field(description="the calibration's coefficients.json")
    warning_level: float = Field(0.6, gt=0)
    limit: float = Field(0.8, gt=0)
    sync: SyncParams = SyncParams()
    filter: FilterParams = FilterParams()

    @model_validator(mode="after")
    def _levels_in_order(self) -> PredictParams:
        if not self.warning_level < self.limit:
            raise ValueError(f"warning_level {self.warning_level:g} must be below limit {self.limit:g}")
        return self


class PipelineParams(_Section):
    memory_mb: float = Field(1024.0, ge=256, description="memory a run may take (MB): it sets the size of the "
                                                          "blocks a long run is processed in; no result depends on it")


class Params(_Section):
    """All stage parameters. Sections are named after their stage; ``pipeline`` holds what no stage's result depends on."""

    pipeline: PipelineParams = PipelineParams()
    ingest: IngestParams = IngestParams()
    sync: SyncParams = SyncParams()
    filter: FilterParams = FilterParams()
    spectrum: SpectrumParams = SpectrumParams()
    fit: FitParams = FitParams()
    report: ReportParams = ReportParams()


class PredictPipelineParams(_Section):
    """Parameters of `fieldtest predict`: ingest, then predict."""

    pipeline: PipelineParams = PipelineParams()
    ingest: IngestParams = IngestParams(only=("posture",))
    predict: PredictParams
