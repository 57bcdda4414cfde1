"""Characteristic wind curve: the wind speed at which the peak D reaches its limit, per train speed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import optimize

from fieldtest.core.vehicle import Vehicle
from fieldtest.sim.dynamics import HalfVehicle, overturning
from fieldtest.sim.wind import Gusts, aero_loads

SFREQ_HZ = 260.0


@dataclass(frozen=True)
class CwcPoint:
    train_speed_kmh: float
    critical_wind_ms: float | None  # None: the limit is not reached below the search ceiling
    peak_D_at_ceiling: float


def peak_D(vehicle: Vehicle, *, train_speed_kmh: float, gust_peak_ms: float, wind_angle_deg: float = 0.0,
           mean_fraction: float = 0.5) -> float:
    """Peak |D| of a single gust of ``gust_peak_ms`` from a mean of ``mean_fraction`` of it.

    The gust has the paper's 0.3 s ramp and 0.3 s hold; there is no turbulence, noise or
    irregularity, so the answer is deterministic.
    """
    v = train_speed_kmh / 3.6
    gust = Gusts(mean_ms=mean_fraction * gust_peak_ms, peaks_ms=(gust_peak_ms,), first_s=4.0, ramp_mean_s=2.0)
    t = np.arange(int(10.0 * SFREQ_HZ)) / SFREQ_HZ
    loads = aero_loads(gust.speed(t), train_speed_mps=v, aero=vehicle.aero, wind_angle_deg=wind_angle_deg)
    _, _, forces = HalfVehicle.build(vehicle, speed_mps=v).respond(loads, sfreq_hz=SFREQ_HZ)
    return float(np.max(np.abs(overturning(forces))))


def characteristic_wind_curve(vehicle: Vehicle, speeds_kmh: np.ndarray, *, limit: float = 0.8,
                              wind_angle_deg: float = 0.0, ceiling_ms: float = 80.0) -> list[CwcPoint]:
    """Critical gust speed for each train speed, by root-finding on :func:`peak_D`."""
    out = []
    for speed in speeds_kmh:
        f = lambda w, s=float(speed): peak_D(vehicle, train_speed_kmh=s, gust_peak_ms=w,  # noqa: E731
                                             wind_angle_deg=wind_angle_deg) - limit
        top = f(ceiling_ms) + limit
        if top < limit:
            out.append(CwcPoint(float(speed), None, top))
            continue
        floor = 1.0  # the weakest gust searched; a limit that low is reached by a weaker one
        if f(floor) >= 0:
            floor = 0.0
            if f(floor) >= 0:  # reached in still air
                out.append(CwcPoint(float(speed), 0.0, top))
                continue
        w = optimize.brentq(f, floor, ceiling_ms, xtol=0.01)
        out.append(CwcPoint(float(speed), float(w), top))
    return out
