"""A simulated field-test run: wind, dynamics, measurement artefacts and the ground truth.

:func:`simulate_run` is pure: a vehicle and a scenario in, arrays and a truth record out.
Writing them as a run folder is the I/O layer's job (:mod:`fieldtest.runner.simulate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy import interpolate
from scipy import signal as sp_signal

from fieldtest.core.dsp import amplitude_spectrum, dominant_frequency, lowpass
from fieldtest.core.models import MODELS, least_squares
from fieldtest.core.peaks import cerr, largest_peaks
from fieldtest.core.spectral_peak import segment_length_s, spectral_peak
from fieldtest.core.vehicle import Vehicle
from fieldtest.core.xcorr import explained_lag, physical_lag
from fieldtest.sim.dynamics import HalfVehicle, overturning
from fieldtest.sim.wind import Gusts, aero_loads, case, field_wind, turbulence

#: The pipeline's default low-pass cut-offs, which the ground truth uses too.
TRUTH_CUTOFF_HZ = {"posture": 2.0, "acceleration": 1.0}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Artefacts(_Strict):
    """What the measurement chain does to the clean signals. All seeded by the scenario's seed."""

    posture_offset_s: float = Field(2.734, description="posture clock zero on the wheelset clock")
    posture_drift_ppm: float = Field(40.0, ge=-500, le=500)
    start_error_s: float = Field(1.2, ge=-1.5, le=1.5, description="error of the posture start stamp")
    noise_roll_deg: float = Field(0.02, ge=0)
    noise_lateral_m: float = Field(0.0005, ge=0)
    noise_force_N: float = Field(300.0, ge=0)
    noise_accel_mps2: float = Field(0.05, ge=0)
    ripple_fraction: float = Field(0.01, ge=0, description="wheel-rotation ripple, fraction of the static wheel load")
    irregularity_rms_m: float = Field(0.001, ge=0, description="lateral track irregularity")
    pulse: bool = False
    pulse_interval_s: tuple[float, float] = (2.0, 6.0)
    pulse_width_s: float = Field(0.1, gt=0)
    gaps: int = Field(0, ge=0)
    gap_max_s: float = Field(0.3, gt=0)
    spikes: int = Field(0, ge=0)
    bias_roll_deg: float = 0.0
    bias_lateral_m: float = 0.0


class Scenario(_Strict):
    """One simulated run."""

    run_id: str = Field("SIM01", pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
    case: Literal["A", "B", "field"] = "A"
    vehicle: str = "crh380a"
    speed_kmh: float = Field(250.0, gt=0, le=500)
    duration_s: float = Field(60.0, ge=5, le=24 * 3600)  # a service day; about 0.55 GB of memory per simulated hour
    sfreq_hz: float = Field(260.0, gt=0)
    seed: int = 0
    leeward_side: Literal["right", "left"] = "right"
    wind_angle_deg: float = Field(0.0, ge=-80, le=80)
    mean_wind_ms: float | None = None
    gust_peaks_ms: tuple[float, ...] | None = None
    gust_interval_s: float = Field(12.0, gt=0)
    gust_first_s: float = Field(12.0, ge=0)
    turbulence_intensity: float = Field(0.08, ge=0, le=0.5)
    moment_fluctuation: float = Field(0.2, ge=0, le=0.5, description=(
        "relative fluctuation of the rolling moment independent of the side force: the centre of "
        "pressure moves with the gusts' yaw angle and structure"))
    deflections: bool = False
    wind_channels: bool = False
    description: str = ""
    artefacts: Artefacts = Artefacts()

    def gusts(self) -> Gusts:
        base = case(self.case)
        return Gusts(
            mean_ms=self.mean_wind_ms if self.mean_wind_ms is not None else base.mean_ms,
            peaks_ms=self.gust_peaks_ms if self.gust_peaks_ms is not None else base.peaks_ms,
            ramp_s=base.ramp_s, hold_s=base.hold_s, interval_s=self.gust_interval_s, first_s=self.gust_first_s,
        )


@dataclass
class SimulatedRun:
    """Both sources on their own clocks, in the vehicle frame (+y right), with the truth."""

    scenario: Scenario
    wheelset_time_s: np.ndarray
    wheelset: dict[str, np.ndarray]
    posture_time_s: np.ndarray
    posture: dict[str, np.ndarray]
    posture_start_offset_s: float  # nominal start stamp of the posture clock, on the wheelset clock
    truth: dict = field(default_factory=dict)


def _wind(scn: Scenario, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    if scn.case == "field":
        base = field_wind(t, rng, mean_ms=scn.mean_wind_ms if scn.mean_wind_ms is not None else 15.0)
        mean = float(np.mean(np.abs(base)))
    else:
        base = scn.gusts().speed(t)
        mean = scn.gusts().mean_ms
    return base + turbulence(t, rng, intensity=scn.turbulence_intensity, mean_ms=mean)


def _irregularity(t: np.ndarray, rng: np.random.Generator, *, speed_mps: float, rms_m: float, sfreq_hz: float):
    """Lateral alignment with wavelengths of 3–70 m, seen at the train's speed."""
    if rms_m <= 0:
        return np.zeros_like(t), np.zeros_like(t)
    lo, hi = speed_mps / 70.0, min(speed_mps / 3.0, 0.4 * sfreq_hz)
    sos = sp_signal.butter(2, [lo, hi], btype="band", fs=sfreq_hz, output="sos")
    y = sp_signal.sosfiltfilt(sos, rng.standard_normal(t.size))
    y *= rms_m / np.std(y)
    return y, np.gradient(y, t)


def _pulse_edges(duration_s: float, rng: np.random.Generator, interval: tuple[float, float]) -> np.ndarray:
    edges = [rng.uniform(0.5, interval[1])]
    while edges[-1] < duration_s:
        edges.append(edges[-1] + rng.uniform(*interval))
    return np.array(edges[:-1])


def _pulse(t_w: np.ndarray, edges: np.ndarray, width_s: float) -> np.ndarray:
    k = np.searchsorted(edges, t_w, side="right") - 1
    high = (k >= 0) & (t_w - edges[np.maximum(k, 0)] < width_s)
    return np.where(high, 5.0, 0.0)


def _truth(scn: Scenario, hv: HalfVehicle, t: np.ndarray, clean: dict[str, np.ndarray], fs: float) -> dict:
    post, acc = TRUTH_CUTOFF_HZ["posture"], TRUTH_CUTOFF_HZ["acceleration"]
    filt = {
        "roll_deg": lowpass(clean["roll_deg"], sfreq_hz=fs, cutoff_hz=post),
        "lateral_m": lowpass(clean["lateral_m"], sfreq_hz=fs, cutoff_hz=post),
        "ay_bogie_mps2": lowpass(clean["ay_bogie_mps2"], sfreq_hz=fs, cutoff_hz=acc),
        "ay_wheelset_mps2": lowpass(clean["ay_wheelset_mps2"], sfreq_hz=fs, cutoff_hz=acc),
    }
    D = lowpass(clean["D"], sfreq_hz=fs, cutoff_hz=post)
    # over the span both logs cover, as the pipeline sees it
    span = (t >= scn.artefacts.posture_offset_s) & (t <= t[-1] - 1.0)
    fits = {name: least_squares(spec, {k: v[span] for k, v in filt.items()}, D[span]) for name, spec in MODELS.items()}
    spectra = {}
    for key, series in (("roll", clean["roll_deg"]), ("lateral", clean["lateral_m"]), ("D", clean["D"]),
                        ("ay_bogie", clean["ay_bogie_mps2"]), ("ay_wheelset", clean["ay_wheelset_mps2"])):
        # the estimator the pipeline uses, on the clean signal: the answer the pipeline should give
        peak = spectral_peak(series[span], sfreq_hz=fs, segment_s=segment_length_s(span.sum() / fs), n_next=9)
        spectra[key] = None if peak is None else {
            "dominant_hz": peak.freq_hz, "uncertainty_hz": peak.uncertainty_hz,
            "half_power_width_hz": peak.half_power_width_hz,
            "amplitude_hz_peak": dominant_frequency(amplitude_spectrum(series[span], sfreq_hz=fs)).to_dict()}
    # the lead of the wheel forces over the posture, which signal-based sync absorbs
    lag = {k: physical_lag(D, filt[k], sfreq_hz=fs) for k in ("roll_deg", "lateral_m")}
    # what cross-correlation sync absorbs: where roll and lateral together explain D best
    lag["roll_deg+lateral_m"] = explained_lag(0.0, D, 0.0, np.column_stack([filt["roll_deg"], filt["lateral_m"]]),
                                              fs=fs, center_s=0.0, half_width_s=0.5)[0]
    idx = largest_peaks(D, sfreq_hz=fs)
    peaks = []
    for i in idx:
        row = {"time_s": float(i / fs), "D": float(D[i])}
        for name, spec in MODELS.items():
            di = float(spec.predict({k: v[i : i + 1] for k, v in filt.items()}, fits[name])[0])
            row[name] = di
            row[f"cerr_{name}"] = float(cerr(di, D[i]))
        peaks.append(row)
    art = scn.artefacts
    return {
        "schema": "fieldtest.truth/1",
        "run_id": scn.run_id,
        "scenario": scn.model_dump(mode="json"),
        "sync": {"offset_s": art.posture_offset_s, "drift_ppm": art.posture_drift_ppm,
                 "start_error_s": art.start_error_s, "physical_lag_s": lag},
        "fits_clean": fits,
        "posture_bias": {"roll_deg": art.bias_roll_deg, "lateral_m": art.bias_lateral_m},
        "modes": [{"name": m.name, "freq_hz": m.freq_hz, "damped_freq_hz": m.damped_freq_hz,
                   "damping_ratio": m.damping_ratio} for m in hv.modes()],
        "spectra": spectra,
        "peaks": peaks,
        "D_max": float(np.max(np.abs(D))),
        "D_max_raw": float(np.max(np.abs(clean["D"]))),
        "filters_hz": dict(TRUTH_CUTOFF_HZ),
    }


def simulate_run(vehicle: Vehicle, scn: Scenario) -> SimulatedRun:
    """Simulate one run of ``scn`` on ``vehicle``.

    The wheelset clock is the simulation's time. The posture system samples at its nominal
    rate on its own clock, which maps to the wheelset clock as
    ``t_w = offset + (1 + drift·1e-6)·t_p`` (as results.json maps the clocks).
    """
    rng = np.random.default_rng(scn.seed)
    fs = scn.sfreq_hz
    v = scn.speed_kmh / 3.6
    t = np.arange(int(round(scn.duration_s * fs))) / fs
    wind = _wind(scn, t, rng)
    loads = aero_loads(wind, train_speed_mps=v, aero=vehicle.aero, wind_angle_deg=scn.wind_angle_deg)
    y_t, v_t = _irregularity(t, rng, speed_mps=v, rms_m=scn.artefacts.irregularity_rms_m, sfreq_hz=fs)
    hv = HalfVehicle.build(vehicle, speed_mps=v)
    wobble = 1.0 + turbulence(t, rng, intensity=scn.moment_fluctuation, mean_ms=1.0, time_scale_s=2.0)
    x, xdot, forces = hv.respond(loads, sfreq_hz=fs, y_t=y_t, v_t=v_t, moment_factor=wobble)
    g = vehicle.geometry
    phi_c, phi_b = x[:, 1], x[:, 3]
    delta_s = x[:, 0] + (g.secondary_height_m - g.carbody_cg_height_m) * phi_c - x[:, 2] \
        - (g.secondary_height_m - g.bogie_cg_height_m) * phi_b
    clean = {
        "roll_deg": np.rad2deg(phi_c),
        # Lateral posture as the paper's kinematics define it (Eqs. 7-12): the secondary and
        # primary lateral deflections plus the wheelsets' own offset from the track.
        "lateral_m": delta_s + forces["delta_p"] + (x[:, 4] - y_t),
        "ay_bogie_mps2": xdot[:, 7],
        "ay_wheelset_mps2": xdot[:, 9],
        "D": overturning(forces),
    }
    truth = _truth(scn, hv, t, clean, fs)
    art = scn.artefacts

    # --- wheelset log (wheelset clock), leeward frame first ----------------------------
    n = t.size
    wheel_hz = v / (2 * np.pi * g.rolling_radius_m)
    static_wheel = (forces["P_lee"][0] + forces["P_wind"][0]) / 2
    ripple = [art.ripple_fraction * static_wheel * np.sin(2 * np.pi * wheel_hz * t + rng.uniform(0, 2 * np.pi))
              for _ in range(2)]
    noise = lambda scale: scale * rng.standard_normal(n)  # noqa: E731
    lee = {
        "P_lee": forces["P_lee"] + ripple[0] + noise(art.noise_force_N),
        "P_wind": forces["P_wind"] + ripple[1] + noise(art.noise_force_N),
        "Q_lee": forces["Q_lee"] + noise(art.noise_force_N),
        "Q_wind": forces["Q_wind"] + noise(art.noise_force_N),
        "ay_bogie": clean["ay_bogie_mps2"] + noise(art.noise_accel_mps2),
        "ay_wheelset": clean["ay_wheelset_mps2"] + noise(art.noise_accel_mps2),
    }
    if scn.deflections:
        eps_s = phi_c - phi_b
        # spring length change, positive when the spring extends
        lee |= {"dz_sec_lee": -g.secondary_semi_spacing_m * eps_s, "dz_sec_wind": g.secondary_semi_spacing_m * eps_s,
                "dz_pri_lee": -g.primary_semi_spacing_m * phi_b, "dz_pri_wind": g.primary_semi_spacing_m * phi_b,
                "dy_sec": delta_s, "dy_pri": forces["delta_p"]}

    # --- posture log (its own clock) ----------------------------------------------------
    drift = 1.0 + art.posture_drift_ppm * 1e-6
    t_p_end = (t[-1] - 1.0 - art.posture_offset_s) / drift
    t_p = np.arange(int(np.floor(t_p_end * fs)) + 1) / fs
    t_at_w = art.posture_offset_s + drift * t_p
    keep = (t_at_w >= t[0]) & (t_at_w <= t[-1])
    t_p, t_at_w = t_p[keep], t_at_w[keep]
    spline = lambda y: interpolate.make_interp_spline(t, y, k=3)(t_at_w)  # noqa: E731
    roll = spline(clean["roll_deg"]) + art.bias_roll_deg + art.noise_roll_deg * rng.standard_normal(t_p.size)
    lateral = spline(clean["lateral_m"]) + art.bias_lateral_m + art.noise_lateral_m * rng.standard_normal(t_p.size)
    for _ in range(art.spikes):
        i = int(rng.integers(10, t_p.size - 10))
        if rng.random() < 0.5:
            roll[i] += rng.choice([-1, 1]) * rng.uniform(2.0, 5.0)
        else:
            lateral[i] += rng.choice([-1, 1]) * rng.uniform(0.1, 0.3)
    posture = {"roll": roll, "lateral": lateral}

    wheelset_extra = {"speed": np.full(n, v), "position": 120_000.0 + v * t}
    if scn.wind_channels:
        wheelset_extra |= {"wind_speed": np.abs(wind), "wind_direction": np.where(wind >= 0, 90.0, 270.0)}
    if art.pulse:
        edges = _pulse_edges(t[-1], rng, art.pulse_interval_s)
        wheelset_extra["sync"] = _pulse(t, edges, art.pulse_width_s)
        posture["sync"] = _pulse(t_at_w, edges, art.pulse_width_s)
        truth["sync"]["pulse_edges_s"] = edges.tolist()

    if art.gaps:
        drop = np.zeros(t_p.size, dtype=bool)
        for _ in range(art.gaps):
            i = int(rng.integers(50, t_p.size - 50))
            drop[i : i + max(2, int(rng.uniform(0.02, art.gap_max_s) * fs))] = True
        t_p = t_p[~drop]
        posture = {k: val[~drop] for k, val in posture.items()}

    wheelset = _to_vehicle_frame(lee, scn.leeward_side) | wheelset_extra
    if scn.leeward_side == "left":
        posture = {k: (-val if k in ("roll", "lateral") else val) for k, val in posture.items()}
    truth["posture_samples"] = int(t_p.size)
    return SimulatedRun(scn, t, wheelset, t_p, posture,
                        posture_start_offset_s=art.posture_offset_s + art.start_error_s, truth=truth)


def _to_vehicle_frame(lee: dict[str, np.ndarray], leeward_side: str) -> dict[str, np.ndarray]:
    """From the simulator's leeward-positive frame to the vehicle's right-positive frame."""
    right = leeward_side == "right"
    sign = 1.0 if right else -1.0
    side = {"lee": "right" if right else "left", "wind": "left" if right else "right"}
    out = {}
    for key, values in lee.items():
        if key.endswith(("_lee", "_wind")):
            base, which = key.rsplit("_", 1)
            lateral = base.startswith("Q")
            out[f"{base}_{side[which]}"] = sign * values if lateral else values
        else:
            out[key] = sign * values  # ay_bogie, ay_wheelset, dy_*
    return out
