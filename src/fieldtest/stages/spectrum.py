"""Spectrum: amplitude spectra, Welch PSDs and dominant frequencies of posture, D and accelerations."""

from __future__ import annotations

import numpy as np

from fieldtest.core.clean import bridge
from fieldtest.core.dsp import Spectrum, amplitude_spectrum, welch_psd
from fieldtest.core.spectral_peak import segment_length_s, spectral_peak
from fieldtest.io.store import read_table, read_table_meta, write_table
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import SpectrumParams
from fieldtest.stages.sync import ALIGNED

NAME, VERSION = "spectrum", 3

#: results.json key → aligned column.
SIGNALS = {"roll": "roll_deg", "lateral": "lateral_m", "D": "D", "ay_bogie": "ay_bogie_mps2",
           "ay_wheelset": "ay_wheelset_mps2"}


def run(ctx: RunContext, params: SpectrumParams) -> StageOutput:
    path = ctx.store.path("sync", ALIGNED)
    meta = read_table_meta(path)
    aligned, _ = read_table(path, ["valid", *(c for c in SIGNALS.values() if c in meta["units"])])
    fs = meta["grid_rate_hz"]
    valid = aligned["valid"].astype(bool)
    amp, psd, spectra, warnings, bridged = {}, {}, {}, [], {}
    freq = psd_freq = None
    for key, column in SIGNALS.items():
        if column not in aligned:
            continue
        ok = valid & np.isfinite(aligned[column])
        if ok.sum() < 16:
            warnings.append(f"spectrum: {key} has too few valid samples for a spectrum")
            spectra[key] = None
            continue
        series = bridge(aligned[column], ok)
        bridged[key] = 1.0 - ok.mean()
        spec = amplitude_spectrum(series, sfreq_hz=fs)
        dens = welch_psd(series, sfreq_hz=fs, segment_s=params.welch_segment_s)
        freq, psd_freq = spec.freq_hz, dens.freq_hz
        amp[key], psd[key] = spec.amplitude, dens.amplitude
        segment_s = segment_length_s(series.size / fs, params.peak_segment_s)
        peak = spectral_peak(series, sfreq_hz=fs, band_hz=params.band_hz, segment_s=segment_s, n_next=params.n_next)
        if peak is None:
            warnings.append(f"spectrum: {key} has no peak in {params.band_hz[0]:g}-{params.band_hz[1]:g} Hz "
                            "(a flat or dead channel?)")
            spectra[key] = None
            continue
        spectra[key] = _describe(peak, spec, params)
        if peak.at_band_edge:
            warnings.append(f"spectrum: {key} is highest at the edge of the {params.band_hz[0]:g}-{params.band_hz[1]:g} "
                            f"Hz band; the reported {peak.freq_hz:.3f} Hz is the highest peak inside it")
        elif not peak.clear:
            warnings.append(f"spectrum: {key} has no clear peak (the highest, at {peak.freq_hz:.3f} Hz, is less than "
                            "twice the band's median, or does not fall to half power inside the band)")
    worst = max(bridged.values(), default=0.0)
    if worst > 0.01:
        warnings.append(f"spectrum: up to {worst:.1%} of a signal is bridged across gaps ({', '.join(bridged)})")
    prov = {"stage": NAME, "stage_version": VERSION, "params": params.model_dump()}
    if freq is not None:
        # stored up to fmax_hz: the motion, the accelerations and the wheel ripple all lie below it
        keep = freq <= params.store_fmax_hz
        freq, amp = freq[keep], {k: v[keep] for k, v in amp.items()}
        write_table(ctx.store.path(NAME, "amplitude.parquet"), {"freq_hz": freq, **amp},
                    {"units": {"freq_hz": "Hz", **{k: meta["units"].get(SIGNALS[k], "") for k in amp}},
                     "provenance": prov})
        write_table(ctx.store.path(NAME, "psd.parquet"), {"freq_hz": psd_freq, **psd},
                    {"units": {"freq_hz": "Hz", **{k: f"({meta['units'].get(SIGNALS[k], '')})^2/Hz" for k in psd}},
                     "provenance": prov})
    return StageOutput(results={"spectra": spectra}, warnings=warnings)


def _describe(peak, spec: Spectrum, params: SpectrumParams) -> dict:
    """results.json's entry: the Welch peak and its uncertainty, with amplitudes from the amplitude spectrum."""
    def amplitude_at(freq_hz: float) -> float:
        near = np.abs(spec.freq_hz - freq_hz) <= max((peak.half_power_width_hz or 0.0) / 2, 2 * spec.resolution_hz)
        return float(spec.amplitude[near].max()) if near.any() else float("nan")

    return {
        "dominant_hz": peak.freq_hz,
        "uncertainty_hz": peak.uncertainty_hz,
        "half_power_width_hz": peak.half_power_width_hz,
        "amplitude": amplitude_at(peak.freq_hz),
        "resolution_hz": peak.resolution_hz,
        "band_hz": list(params.band_hz),
        "at_band_edge": peak.at_band_edge,
        "clear_peak": peak.clear,
        "n_segments": peak.n_segments,
        "next_peaks": [{"freq_hz": f, "amplitude": amplitude_at(f)} for f, _ in peak.next_peaks],
    }


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=(f"sync/{ALIGNED}",),
    writes=(f"{NAME}/amplitude.parquet", f"{NAME}/psd.parquet"),
    func=run,
    description="single-sided amplitude spectra and Welch PSDs; dominant frequency from a Welch average, "
                "with a jackknife uncertainty and its half-power width",
)
