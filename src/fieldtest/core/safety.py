"""Exceedance events of a safety index over a limit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fieldtest.core.clean import segments


@dataclass(frozen=True)
class Exceedance:
    index: str
    start_s: float
    end_s: float
    max: float
    position_m: float | None = None

    def to_dict(self) -> dict:
        out = {"index": self.index, "start_s": self.start_s, "end_s": self.end_s, "max": self.max}
        if self.position_m is not None:
            out["position_m"] = self.position_m
        return out


def exceedances(name: str, t: np.ndarray, x: np.ndarray, *, limit: float, min_duration_s: float = 0.0,
                valid: np.ndarray | None = None, position_m: np.ndarray | None = None,
                merge_gap_s: float = 0.0) -> list[Exceedance]:
    """Stretches where ``|x|`` exceeds ``limit`` for at least ``min_duration_s``.

    ``max`` keeps the sign of the extreme (a reversed-wind event shows a negative D). Events
    closer than ``merge_gap_s`` are merged. Invalid samples never start or extend an event.
    """
    mag = np.abs(np.asarray(x, dtype=float))
    over = np.isfinite(mag) & (mag > limit)
    if valid is not None:
        over &= np.asarray(valid, dtype=bool)
    runs = segments(over)
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and t[a] - t[merged[-1][1] - 1] <= merge_gap_s:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    events = []
    for a, b in merged:
        if t[b - 1] - t[a] < min_duration_s:
            continue
        i = a + int(np.nanargmax(np.where(over[a:b], mag[a:b], -np.inf)))
        pos = float(position_m[a]) if position_m is not None and np.isfinite(position_m[a]) else None
        events.append(Exceedance(name, float(t[a]), float(t[b - 1]), float(x[i]), pos))
    return events
