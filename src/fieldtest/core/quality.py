"""Plausibility checks of a logged channel: dead (flat), clipped (saturated), implausible for its unit."""

from __future__ import annotations

import numpy as np

#: Largest magnitude that is physically plausible for each canonical signal, in internal units.
PLAUSIBLE_MAX: dict[str, float] = {
    "P_left": 1e6, "P_right": 1e6, "Q_left": 5e5, "Q_right": 5e5,
    "ay_bogie": 200.0, "ay_wheelset": 500.0,
    "dz_sec_left": 0.5, "dz_sec_right": 0.5, "dz_pri_left": 0.2, "dz_pri_right": 0.2, "dy_sec": 0.5, "dy_pri": 0.1,
    "speed": 150.0, "roll": 30.0, "yaw": 30.0, "pitch": 30.0, "lateral": 1.0, "vertical": 1.0,
    "wind_speed": 100.0,
}
#: Smallest typical magnitude: a wheel load far below it suggests a unit off by 1000.
PLAUSIBLE_MIN_TYPICAL: dict[str, float] = {"P_left": 2e3, "P_right": 2e3}


#: Signals that always move while a train runs: flat or clipped means the sensor is at fault.
DYNAMIC = frozenset({"P_left", "P_right", "Q_left", "Q_right", "ay_bogie", "ay_wheelset", "dz_sec_left",
                     "dz_sec_right", "dz_pri_left", "dz_pri_right", "dy_sec", "dy_pri", "roll", "lateral", "yaw",
                     "pitch", "vertical"})


def channel_problems(signal: str, x: np.ndarray, *, unit_label: str, min_clip_run: int = 10,
                     min_clip_fraction: float = 0.002) -> tuple[list[str], list[str]]:
    """Problems of a channel: (flat or clipped, implausible for its declared unit).

    Flat and clipped are checked only for :data:`DYNAMIC` signals (a constant speed or wind
    direction is fine); they are warnings. Implausible magnitudes (raw counts, a unit off
    by 1000) are returned apart, so that the caller can refuse them. ``x`` is in internal
    units; ``unit_label`` names the declared unit.
    """
    is_finite = np.isfinite(x)
    finite = x if is_finite.all() else x[is_finite]  # no copy of a clean channel: long logs stay lean
    del is_finite
    if finite.size < 2:
        return [], []
    out, implausible = [], []
    lo, hi = float(finite.min()), float(finite.max())
    dynamic = signal in DYNAMIC
    if dynamic and hi == lo:
        return [f"{signal} is flat at {lo:g} for the whole record (a dead sensor?)"], []
    for value, side in ((hi, "maximum"), (lo, "minimum")) if dynamic else ():
        at = x == value  # value is the extreme itself, so equality is exact
        n = int(np.count_nonzero(at))
        if n < max(min_clip_run, min_clip_fraction * x.size):
            continue
        longest = _longest_run(at)
        if longest >= min_clip_run:
            out.append(f"{signal} sits at its {side} {value:g} in {n} samples ({n / x.size:.1%}), "
                       f"in runs of up to {longest}: clipped (saturated) at the sensor's range?")
    peak = max(abs(lo), abs(hi))
    limit = PLAUSIBLE_MAX.get(signal)
    if limit is not None and peak > limit:
        implausible.append(f"{signal} reaches {peak:.4g} in internal units, implausible for a declared unit of "
                   f"{unit_label!r} (expected at most {limit:g}); is the unit right?")
    typical = PLAUSIBLE_MIN_TYPICAL.get(signal)
    if typical is not None:
        median = float(np.median(np.abs(finite), overwrite_input=True))
        if median < typical:
            implausible.append(f"{signal} has a median of {median:.4g} N, far below a wheel load; "
                       f"is the declared unit {unit_label!r} right?")
    return out, implausible


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(m))
    return int((edges[1::2] - edges[::2]).max())
