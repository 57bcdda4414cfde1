"""Crosswind: the gust profile of the paper's Fig. 9b, a 'field' scenario, and quasi-static loads.

Wind speed is signed: positive blows toward the vehicle's leeward side (+y in the simulator's
frame); negative is a reversed wind (Case B).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal as sp_signal

from fieldtest.core.vehicle import Aero, polyval


@dataclass(frozen=True)
class Gusts:
    """A mean wind, then gusts that ramp up over ``ramp_s``, hold ``hold_s`` and ramp down.

    ``peaks_ms`` are signed peak speeds, one per gust; a gust of the opposite sign to the
    mean reverses the wind (Case B). Gusts start at ``first_s`` and ``interval_s`` apart.
    """

    mean_ms: float
    peaks_ms: tuple[float, ...]
    ramp_s: float = 0.3
    hold_s: float = 0.3
    interval_s: float = 10.0
    first_s: float = 10.0
    ramp_mean_s: float = 3.0  # the mean wind builds up over this time from the start

    def speed(self, t: np.ndarray) -> np.ndarray:
        """Wind speed at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        v = self.mean_ms * np.clip(t / self.ramp_mean_s, 0.0, 1.0) if self.ramp_mean_s > 0 else np.full_like(t, self.mean_ms)
        for i, peak in enumerate(self.peaks_ms):
            t0 = self.first_s + i * self.interval_s
            rise = np.clip((t - t0) / self.ramp_s, 0.0, 1.0)
            fall = np.clip((t - (t0 + self.ramp_s + self.hold_s)) / self.ramp_s, 0.0, 1.0)
            v = v + (peak - self.mean_ms) * (rise - fall)
        return v


def case(name: str) -> Gusts:
    """The paper's Table 1 cases: mean 15 m/s; Case A two 30 m/s gusts, Case B 25 m/s then reversed."""
    if name == "A":
        return Gusts(mean_ms=15.0, peaks_ms=(30.0, 30.0))
    if name == "B":
        return Gusts(mean_ms=15.0, peaks_ms=(25.0, -25.0))
    raise ValueError(f"case {name!r} is not 'A' or 'B'")


def field_wind(t: np.ndarray, rng: np.random.Generator, *, mean_ms: float = 15.0, spread_ms: float = 7.0,
               plateau_s: tuple[float, float] = (15.0, 40.0), ramp_s: float = 2.0) -> np.ndarray:
    """Wind that steps between plateaus as the train passes cuttings, embankments and bridges."""
    t = np.asarray(t, dtype=float)
    edges = [float(t[0])]
    while edges[-1] < t[-1]:
        edges.append(edges[-1] + rng.uniform(*plateau_s))
    levels = np.maximum(0.0, mean_ms + spread_ms * rng.standard_normal(len(edges)))
    levels[0] = mean_ms
    v = np.full_like(t, levels[0])
    for edge, (lo, hi) in zip(edges[1:], zip(levels[:-1], levels[1:]), strict=False):
        v += (hi - lo) * np.clip((t - edge) / ramp_s, 0.0, 1.0)
    return v


def turbulence(t: np.ndarray, rng: np.random.Generator, *, intensity: float, mean_ms: float,
               time_scale_s: float = 1.5) -> np.ndarray:
    """Gaussian turbulence, first-order low-passed white noise with standard deviation ``intensity·mean``."""
    if intensity <= 0 or t.size < 2:
        return np.zeros_like(t, dtype=float)
    dt = float(t[1] - t[0])
    a = np.exp(-dt / time_scale_s)
    white = rng.standard_normal(t.size)
    x = sp_signal.lfilter([np.sqrt(1 - a * a)], [1.0, -a], white)
    return intensity * abs(mean_ms) * x


def aero_loads(wind_ms: np.ndarray, *, train_speed_mps: float, aero: Aero, wind_angle_deg: float = 0.0
               ) -> dict[str, np.ndarray]:
    """Quasi-static aerodynamic loads on the whole car-body, Eqs. (26)-(29).

    ``v_res² = (v_t + v_w sin α)² + (v_w cos α)²`` and ``β = arctan(v_w cos α / (v_t + v_w sin α))``,
    with α the wind's angle from the normal to the track. ``F_i = ½ρS·C_Fi(β)·v_res²`` and
    ``M_x = ½ρSL·C_Mx(β)·v_res²``. Returns ``F_y``, ``F_z`` (N; lift positive up), ``M_x`` (N·m),
    ``beta_rad`` and ``v_res_ms``.
    """
    alpha = np.deg2rad(wind_angle_deg)
    along = train_speed_mps + np.abs(wind_ms) * np.sin(alpha)
    across = np.asarray(wind_ms, dtype=float) * np.cos(alpha)
    v2 = along**2 + across**2
    beta = np.arctan2(across, along)
    q = 0.5 * aero.air_density_kg_m3 * aero.reference_area_m2 * v2
    return {
        "F_y": q * polyval(aero.C_Fy, beta),
        "F_z": q * polyval(aero.C_Fz, beta),
        "M_x": q * aero.reference_length_m * polyval(aero.C_Mx, beta),
        "beta_rad": beta,
        "v_res_ms": np.sqrt(v2),
    }
