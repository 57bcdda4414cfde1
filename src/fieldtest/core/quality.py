"""Plausibility checks of a logged channel: dead (flat), clipped (saturated), implausible for its unit."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from fieldtest.core.blocks import median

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
    x = np.asarray(x)
    return channel_problems_blocks(signal, lambda: iter([x]), unit_label=unit_label, min_clip_run=min_clip_run,
                                   min_clip_fraction=min_clip_fraction)


def channel_problems_blocks(signal: str, blocks: Callable[[], Iterable[np.ndarray]], *, unit_label: str,
                            min_clip_run: int = 10, min_clip_fraction: float = 0.002) -> tuple[list[str], list[str]]:
    """:func:`channel_problems` of a channel given as consecutive blocks (``blocks()`` is called once per pass)."""
    size = n_finite = 0
    lo, hi = np.inf, -np.inf
    for x in blocks():
        ok = np.isfinite(x)
        n = int(np.count_nonzero(ok))
        finite = x if n == x.size else x[ok]  # no copy of a block without NaN or inf, the usual one
        size += x.size
        n_finite += n
        if n:
            lo, hi = min(lo, float(finite.min())), max(hi, float(finite.max()))
    if n_finite < 2:
        return [], []
    out, implausible = [], []
    dynamic = signal in DYNAMIC
    if dynamic and hi == lo:
        return [f"{signal} is flat at {lo:g} for the whole record (a dead sensor?)"], []
    if dynamic:
        for value, side in ((hi, "maximum"), (lo, "minimum")):
            # value is the extreme itself, so equality is exact; the runs are only looked at when
            # enough samples sit there, which a healthy channel's extremes never do
            n = sum(int(np.count_nonzero(x == value)) for x in blocks())
            if n < max(min_clip_run, min_clip_fraction * size):
                continue
            longest, run = 0, 0  # run: the stretch at the value still open at the end of the last block
            for x in blocks():
                longest, run = _runs(x == value, longest, run)
            if longest < min_clip_run:
                continue
            out.append(f"{signal} sits at its {side} {value:g} in {n} samples ({n / size:.1%}), "
                       f"in runs of up to {longest}: clipped (saturated) at the sensor's range?")
    peak = max(abs(lo), abs(hi))
    limit = PLAUSIBLE_MAX.get(signal)
    if limit is not None and peak > limit:
        implausible.append(f"{signal} reaches {peak:.4g} in internal units, implausible for a declared unit of "
                           f"{unit_label!r} (expected at most {limit:g}); is the unit right?")
    typical = PLAUSIBLE_MIN_TYPICAL.get(signal)
    if typical is not None:
        mid = median(lambda: (np.abs(x) for x in blocks()))
        if mid < typical:
            implausible.append(f"{signal} has a median of {mid:.4g} N, far below a wheel load; "
                               f"is the declared unit {unit_label!r} right?")
    return out, implausible


def _runs(mask: np.ndarray, longest: int, run: int) -> tuple[int, int]:
    """The longest stretch of True so far, and the one still open, after one more block ``mask``."""
    if not mask.any():
        return longest, 0
    if mask.all():
        return max(longest, run + mask.size), run + mask.size
    head = int(np.argmin(mask))  # True values at the start continue the open stretch
    tail = int(np.argmin(mask[::-1]))
    return max(longest, run + head, _longest_run(mask)), tail


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    edges = np.flatnonzero(np.diff(m))
    return int((edges[1::2] - edges[::2]).max())
