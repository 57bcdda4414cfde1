"""Spectrum: amplitude spectra, Welch PSDs and dominant frequencies of posture, D and accelerations."""

from __future__ import annotations

import numpy as np

from fieldtest.core.blocks import block_rows, spans
from fieldtest.core.clean import bridge
from fieldtest.core.dsp import Spectrum, amplitude_spectrum, segment_psds, welch_psd
from fieldtest.core.spectral_peak import (
    band_bins,
    peak_of_segments,
    segment_length_s,
    spectral_peak,
)
from fieldtest.io.blocks import TableReader
from fieldtest.io.tables import write_table
from fieldtest.stages.base import RunContext, Stage, StageOutput
from fieldtest.stages.params import SpectrumParams
from fieldtest.stages.sync import ALIGNED

NAME, VERSION = "spectrum", 4

#: results.json key → aligned column.
SIGNALS = {"roll": "roll_deg", "lateral": "lateral_m", "D": "D", "ay_bogie": "ay_bogie_mps2",
           "ay_wheelset": "ay_wheelset_mps2"}


class _Record:
    """What the spectra of one signal are made of: from the whole record, or summed over blocks."""

    def __init__(self) -> None:
        self.amp_sum = self.psd_sum = self.peak_segments = None
        self.amp_n = self.psd_n = 0
        self.f_amp = self.f_psd = self.f_peak = None
        self.invalid = self.n = 0


def _whole(reader: TableReader, column: str, fs: float, params: SpectrumParams
           ) -> tuple[Spectrum, Spectrum, object, float] | None:
    """Spectra of a record short enough to be held: the amplitude spectrum of the whole record."""
    cols = reader.read(["valid", column])
    ok = cols["valid"].astype(bool) & np.isfinite(cols[column])
    if ok.sum() < 16:
        return None
    series = bridge(cols[column], ok)
    spec = amplitude_spectrum(series, sfreq_hz=fs)
    dens = welch_psd(series, sfreq_hz=fs, segment_s=params.welch_segment_s)
    segment_s = segment_length_s(series.size / fs, params.peak_segment_s)
    peak = spectral_peak(series, sfreq_hz=fs, band_hz=params.band_hz, segment_s=segment_s, n_next=params.n_next)
    return spec, dens, peak, 1.0 - ok.mean()


def _long(reader: TableReader, columns: list[str], fs: float, params: SpectrumParams, *, memory_mb: float
          ) -> dict[str, tuple[Spectrum, Spectrum, object, float] | None]:
    """Spectra of a long record, block by block: every spectrum is a mean over segments.

    The amplitude spectrum is the mean of the amplitude spectra of consecutive
    ``amplitude_segment_s`` segments (a remainder shorter than one is left out); the Welch
    PSDs and the dominant frequency's segments are those of the whole record. Gaps are
    bridged within each block and a margin of ``welch_segment_s`` around it.
    """
    n = reader.n_rows
    amp_n = int(round(params.amplitude_segment_s * fs))
    welch_n = int(round(params.welch_segment_s * fs))
    peak_n = int(round(params.peak_segment_s * fs))
    hops = [amp_n, welch_n // 2, peak_n // 2]
    unit = int(np.lcm.reduce(hops))
    block = max(unit, block_rows(memory_mb, 4 * len(columns) + 2) // unit * unit)
    margin = welch_n
    acc = {c: _Record() for c in columns}
    for a, b in spans(n, block):
        lo, hi = max(0, a - margin), min(n, b + max(welch_n, peak_n) + margin)
        cols = reader.read(["valid", *columns], lo, hi)
        valid = cols["valid"].astype(bool)
        for c in columns:
            r = acc[c]
            ok = valid & np.isfinite(cols[c])
            r.invalid += int((~ok[a - lo: b - lo]).sum())
            r.n += b - a
            if ok.sum() < 2:
                continue
            x = bridge(cols[c], ok)
            own = x[a - lo: b - lo]
            for k in range(own.size // amp_n):
                spec = amplitude_spectrum(own[k * amp_n:(k + 1) * amp_n], sfreq_hz=fs)
                r.f_amp = spec.freq_hz
                r.amp_sum = spec.amplitude if r.amp_sum is None else r.amp_sum + spec.amplitude
                r.amp_n += 1
            welch = x[a - lo: min(n, b - welch_n // 2 + welch_n) - lo]
            if welch.size >= welch_n:
                f, S = segment_psds(welch, sfreq_hz=fs, segment_s=params.welch_segment_s)
                r.f_psd = f
                r.psd_sum = S.sum(axis=0) if r.psd_sum is None else r.psd_sum + S.sum(axis=0)
                r.psd_n += S.shape[0]
            part = x[a - lo: min(n, b - peak_n // 2 + peak_n) - lo]
            if part.size >= peak_n:
                f, S = segment_psds(part, sfreq_hz=fs, segment_s=params.peak_segment_s)
                keep = band_bins(f, params.band_hz)
                r.f_peak = f
                r.peak_segments = S[:, :keep] if r.peak_segments is None else np.vstack([r.peak_segments,
                                                                                         S[:, :keep]])
    out = {}
    for c, r in acc.items():
        if r.amp_n == 0 or r.psd_n == 0 or r.peak_segments is None or r.peak_segments.shape[0] < 2:
            out[c] = None
            continue
        peak = peak_of_segments(r.f_peak[: r.peak_segments.shape[1]], r.peak_segments, band_hz=params.band_hz,
                                n_next=params.n_next)
        out[c] = (Spectrum(r.f_amp, r.amp_sum / r.amp_n), Spectrum(r.f_psd, r.psd_sum / r.psd_n), peak,
                  r.invalid / r.n, r.amp_n)
    return out


def run(ctx: RunContext, params: SpectrumParams) -> StageOutput:
    reader = TableReader(ctx.store.path("sync", ALIGNED))
    meta = reader.meta
    fs = meta["grid_rate_hz"]
    present = {k: c for k, c in SIGNALS.items() if c in meta["units"]}
    long = reader.n_rows > params.whole_record_max_s * fs
    if long:
        found = _long(reader, list(present.values()), fs, params, memory_mb=ctx.memory_mb)
        method = None
    amp, psd, spectra, warnings, bridged = {}, {}, {}, [], {}
    freq = psd_freq = None
    for key, column in present.items():
        got = found[column] if long else _whole(reader, column, fs, params)
        if got is None:
            warnings.append(f"spectrum: {key} has too few valid samples for a spectrum")
            spectra[key] = None
            continue
        spec, dens, peak, bridged[key] = got[:4]
        if long:
            method = f"mean of the amplitude spectra of {got[4]} segments of {params.amplitude_segment_s:g} s"
        freq, psd_freq = spec.freq_hz, dens.freq_hz
        amp[key], psd[key] = spec.amplitude, dens.amplitude
        if peak is None:
            warnings.append(f"spectrum: {key} has no peak in {params.band_hz[0]:g}-{params.band_hz[1]:g} Hz "
                            "(a flat or dead channel?)")
            spectra[key] = None
            continue
        spectra[key] = _describe(peak, spec, params)
        spectra[key]["amplitude_spectrum"] = method if long else "whole record"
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
                     "amplitude_spectrum": method if long else "whole record", "provenance": prov})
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
        "damping_ratio": peak.damping_ratio,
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
