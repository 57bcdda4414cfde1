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


class ExceedanceFinder:
    """Stretches where ``|x|`` exceeds ``limit``, over consecutive blocks of a record.

    A stretch that runs across a seam is joined into one, so blocks give exactly the events
    of the whole record. See :func:`exceedances`.
    """

    def __init__(self, name: str, *, limit: float, min_duration_s: float = 0.0, merge_gap_s: float = 0.0) -> None:
        self.name, self.limit, self.min_duration_s, self.merge_gap_s = name, limit, min_duration_s, merge_gap_s
        # per stretch: first row, row after it, start time, end time, signed extreme, |extreme|, position
        self._runs: list[list] = []

    def add(self, t: np.ndarray, x: np.ndarray, *, start: int, valid: np.ndarray | None = None,
            position_m: np.ndarray | None = None) -> None:
        """A block of consecutive rows, the first being row ``start`` of the record."""
        x = np.asarray(x, dtype=float)
        mag = np.abs(x)
        over = np.isfinite(mag) & (mag > self.limit)
        if valid is not None:
            over &= np.asarray(valid, dtype=bool)
        for a, b in segments(over):
            i = a + int(np.argmax(mag[a:b]))
            pos = float(position_m[a]) if position_m is not None and np.isfinite(position_m[a]) else None
            run = [start + a, start + b, float(t[a]), float(t[b - 1]), float(x[i]), float(mag[i]), pos]
            last = self._runs[-1] if self._runs else None
            if last is not None and last[1] == run[0]:  # the same stretch, across the seam
                last[1], last[3] = run[1], run[3]
                if run[5] > last[5]:
                    last[4], last[5] = run[4], run[5]
            else:
                self._runs.append(run)

    def events(self) -> list[Exceedance]:
        merged: list[list] = []
        for run in self._runs:
            if merged and run[2] - merged[-1][3] <= self.merge_gap_s:
                last = merged[-1]
                last[1], last[3] = run[1], run[3]
                if run[5] > last[5]:
                    last[4], last[5] = run[4], run[5]
            else:
                merged.append(list(run))
        return [Exceedance(self.name, r[2], r[3], r[4], r[6]) for r in merged if r[3] - r[2] >= self.min_duration_s]


def exceedances(name: str, t: np.ndarray, x: np.ndarray, *, limit: float, min_duration_s: float = 0.0,
                valid: np.ndarray | None = None, position_m: np.ndarray | None = None,
                merge_gap_s: float = 0.0) -> list[Exceedance]:
    """Stretches where ``|x|`` exceeds ``limit`` for at least ``min_duration_s``.

    ``max`` keeps the sign of the extreme (a reversed-wind event shows a negative D). Events
    closer than ``merge_gap_s`` are merged. Invalid samples never start or extend an event.
    """
    finder = ExceedanceFinder(name, limit=limit, min_duration_s=min_duration_s, merge_gap_s=merge_gap_s)
    finder.add(t, x, start=0, valid=valid, position_m=position_m)
    return finder.events()
