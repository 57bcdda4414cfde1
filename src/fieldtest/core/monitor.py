"""Causal D̂ for live monitoring: posture samples in, chunk by chunk; D̂, its band and a state out.

:class:`Estimator` holds everything a sample needs from the past and nothing more: the last
raw sample (to interpolate onto the grid), the trailing despiking window and the low-pass
filter's state. So memory does not grow with the log. Each chunk is processed in the order
``trailing Hampel despike → linear interpolation onto a uniform grid → causal Butterworth
low-pass (sosfilt with carried state) → D̂ = C·θ + E·y + j → prediction band``.

The batch pipeline low-passes with ``sosfiltfilt`` (zero phase). A causal filter cannot: its
output lags its input by the group delay (:func:`filter_delay_s`, 0.22 s for the
default 4th-order 2 Hz Butterworth in the 0.2–1 Hz band of car-body motion). That lag is the
monitor's only look-ahead cost, and the limit of its agreement with ``fieldtest predict``.

A gap of more than ``max_gap_samples`` of the source's own steps, a NaN burst, or a logger
clock that jumps back (a restart) restarts the filter; the first ``settle_s`` after a
restart are marked invalid. :class:`Alarm` turns the band's outer edge into states ``ok``,
``warn`` and ``alarm`` with hysteresis and a minimum duration. :class:`Decimator` keeps, of
every output interval, the sample whose band edge lies farthest from zero, so no peak is
lost between output lines.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sp_signal

from fieldtest.core.band import Band, coefficient_sd
from fieldtest.core.clean import bridge_limit_s, segments
from fieldtest.core.dsp import butter_lowpass_sos
from fieldtest.core.models import ModelSpec
from fieldtest.errors import ConfigError

_MAD_TO_SIGMA = 1.4826
STATES = ("ok", "warn", "alarm")


def filter_delay_s(*, sfreq_hz: float, cutoff_hz: float, order: int, band_hz: tuple[float, float] = (0.2, 1.0)
                   ) -> float:
    """The causal low-pass's mean group delay over ``band_hz``: how far D̂ lags the posture."""
    b, a = sp_signal.sos2tf(butter_lowpass_sos(sfreq_hz=sfreq_hz, cutoff_hz=cutoff_hz, order=order))
    freqs = np.linspace(*band_hz, 9)
    _, delay = sp_signal.group_delay((b, a), w=freqs, fs=sfreq_hz)
    return float(np.mean(delay) / sfreq_hz)


@dataclass
class Block:
    """D̂ on the grid for one chunk of input; ``epoch`` counts logger clock restarts."""

    t: np.ndarray
    D_hat: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    valid: np.ndarray
    epoch: int

    @property
    def outer(self) -> np.ndarray:
        """The band's edge farthest from zero: what |D| could reach."""
        return np.maximum(self.hi, -self.lo)

    @classmethod
    def empty(cls, epoch: int) -> Block:
        e = np.empty(0)
        return cls(e, e, e, e, np.empty(0, dtype=bool), epoch)


@dataclass
class Estimator:
    """Causal D̂ from posture, one chunk at a time (see the module docstring)."""

    spec: ModelSpec
    coefficients: dict[str, float]
    band: Band | None
    interval: tuple[float, float]  # the constant band of an older coefficients.json, when ``band`` is None
    se: dict[str, float]
    sfreq_hz: float = 260.0
    cutoff_hz: float = 2.0
    order: int = 4
    max_gap_samples: int = 3  # missing source samples bridged, in the source's own steps (as in batch)
    settle_s: float = 1.0
    despike_half_window: int = 5
    despike_n_sigma: float = 6.0
    despike_floor: dict[str, float] = field(default_factory=dict)  # per regressor, in its unit
    epoch: int = 0
    restarts: int = 0
    _last_t: float | None = None
    _last_x: np.ndarray | None = None
    _tail: np.ndarray | None = None  # the despiking window's past raw samples (rows) per regressor
    _next_grid: float | None = None
    _zi: np.ndarray | None = None
    _settle_until: float = -np.inf
    _gap_s: float | None = None

    def __post_init__(self) -> None:
        self._sos = butter_lowpass_sos(sfreq_hz=self.sfreq_hz, cutoff_hz=self.cutoff_hz, order=self.order)
        self._zi_unit = sp_signal.sosfilt_zi(self._sos)

    # -- one chunk -------------------------------------------------------------------------
    def push(self, t: np.ndarray, columns: dict[str, np.ndarray]) -> list[Block]:
        """Process raw samples ``t`` (logger clock, s) with their regressor ``columns``.

        Returns one block per logger clock epoch the chunk touches (a clock that jumps back
        starts a new epoch: everything restarts from there).
        """
        t = np.asarray(t, dtype=float)
        x = np.column_stack([np.asarray(columns[r], dtype=float) for r in self.spec.regressors])
        ok = np.isfinite(t) & np.isfinite(x).all(axis=1)  # a NaN burst is a gap
        t, x = t[ok], x[ok]
        blocks = []
        for k, idx in enumerate(np.split(np.arange(t.size), np.flatnonzero(np.diff(t) < 0) + 1)):
            if not idx.size:
                continue
            if k > 0 or (self._last_t is not None and t[idx[0]] < self._last_t):
                self._restart_epoch()
            blocks.append(self._chunk(t[idx], x[idx]))
        return blocks or [Block.empty(self.epoch)]

    def _restart_epoch(self) -> None:
        self.epoch += 1
        self._last_t = self._last_x = self._tail = self._next_grid = self._zi = self._gap_s = None

    def _despike(self, x: np.ndarray) -> np.ndarray:
        h = self.despike_half_window
        size = 2 * h + 1
        past = self._tail if self._tail is not None else np.repeat(x[:1], size - 1, axis=0)
        full = np.concatenate([past, x])
        windows = np.lib.stride_tricks.sliding_window_view(full, size, axis=0)  # (n, k, size)
        med = np.median(windows, axis=2)
        dev = np.abs(x - med)
        mad = np.median(np.abs(windows - med[:, :, None]), axis=2)
        floor = np.array([self.despike_floor.get(r, 0.0) for r in self.spec.regressors])
        spike = (dev > self.despike_n_sigma * _MAD_TO_SIGMA * mad) & (dev > floor)
        self._tail = full[-(size - 1):]
        return np.where(spike, med, x)

    def _chunk(self, t: np.ndarray, x: np.ndarray) -> Block:
        if self._gap_s is None and t.size >= 8:  # the source's own step, from its first samples
            self._gap_s = bridge_limit_s(t, self.max_gap_samples)
        max_gap = self._gap_s if self._gap_s is not None else (self.max_gap_samples + 1.5) / self.sfreq_hz
        x = self._despike(x)
        if self._last_t is not None:
            tt, xx = np.concatenate([[self._last_t], t]), np.concatenate([self._last_x[None, :], x])
        else:
            tt, xx = t, x
        step = 1.0 / self.sfreq_hz
        start = self._next_grid if self._next_grid is not None else t[0]
        n = int(np.floor((tt[-1] - start) / step + 1e-9)) + 1 if tt[-1] >= start else 0
        self._last_t, self._last_x = float(t[-1]), x[-1].copy()
        if n <= 0:
            return Block.empty(self.epoch)
        grid = start + step * np.arange(n)
        self._next_grid = float(grid[-1] + step)
        left = np.clip(np.searchsorted(tt, grid, side="right") - 1, 0, max(tt.size - 2, 0))
        span = tt[left + 1] - tt[left] if tt.size > 1 else np.zeros(n)
        # a grid point on a sample is that sample, whatever gap follows it (chunks then cannot matter)
        on_sample = np.abs(grid - tt[left]) <= 1e-9 * max(1.0, abs(float(tt[-1])))
        valid = (span <= max_gap) | on_sample | (tt.size == 1)
        cols = np.column_stack([np.interp(grid, tt, xx[:, k]) for k in range(xx.shape[1])])
        filt = np.full_like(cols, np.nan)
        settled = np.zeros(n, dtype=bool)
        for a, b in segments(valid):
            if a > 0 or self._zi is None:  # after a gap (or at the start): restart at steady state
                self._zi = self._zi_unit[:, :, None] * cols[a][None, None, :]
                self._settle_until = grid[a] + self.settle_s
                self.restarts += 1
            filt[a:b], self._zi = sp_signal.sosfilt(self._sos, cols[a:b], axis=0, zi=self._zi)
            settled[a:b] = grid[a:b] >= self._settle_until
        if not valid[-1]:
            self._zi = None
        valid &= settled
        named = {r: filt[:, k] for k, r in enumerate(self.spec.regressors)}
        d_hat = self.spec.predict(named, self.coefficients)
        if self.band is not None:
            pairs = zip(self.spec.coefficients, self.spec.regressors, strict=True)
            sd = coefficient_sd({c: named[r] for c, r in pairs}, self.se)
            lo, hi = self.band.limits(d_hat, sd)
        else:
            lo, hi = d_hat + self.interval[0], d_hat + self.interval[1]
        return Block(grid, d_hat, lo, hi, valid, self.epoch)


@dataclass
class Alarm:
    """``ok → warn → alarm → ok`` on the band's outer edge (:attr:`Block.outer`), with hysteresis
    and a minimum duration.

    A state is entered once the upper edge has stayed at or above its level for
    ``min_duration_s``, and left once it has stayed below ``level − hysteresis`` as long.
    Invalid samples hold the state.
    """

    warn: float = 0.6
    alarm: float = 0.8
    hysteresis: float = 0.05
    min_duration_s: float = 0.1
    state: int = 0
    _candidate: int = 0
    _since: float | None = None

    def __post_init__(self) -> None:
        # levels out of order would raise 'alarm' without 'warn' first, or never leave a state
        if not 0 < self.warn < self.alarm:
            raise ConfigError(f"the levels must satisfy 0 < warn < alarm; got warn {self.warn:g}, "
                              f"alarm {self.alarm:g}")
        if not 0 <= self.hysteresis < self.warn:
            raise ConfigError(f"hysteresis {self.hysteresis:g} must be at least 0 and below warn {self.warn:g}, "
                              "or the 'warn' state could never be left")
        if self.min_duration_s < 0:
            raise ConfigError(f"min_duration_s {self.min_duration_s:g} must be at least 0")

    def update(self, t: np.ndarray, upper: np.ndarray, valid: np.ndarray) -> list[tuple[float, int, int, int]]:
        """Feed samples; returns the changes as ``(time, index in this chunk, from, to)``."""
        level = np.where(upper >= self.alarm, 2, np.where(upper >= self.warn, 1, 0))
        down = np.where(upper >= self.alarm - self.hysteresis, 2, np.where(upper >= self.warn - self.hysteresis, 1, 0))
        changes = []
        # quiet stretches (nothing above or below the state, nothing pending) cost no Python loop
        busy = np.flatnonzero(valid & ((level > self.state) | (down < self.state)))
        if self._candidate == self.state and not busy.size:
            return changes
        first = 0 if self._candidate != self.state else int(busy[0])
        for i in range(first, t.size):
            if not valid[i]:
                continue
            want = level[i] if level[i] > self.state else (down[i] if down[i] < self.state else self.state)
            if want == self.state:
                self._candidate, self._since = self.state, None
                continue
            if want != self._candidate or self._since is None:
                self._candidate, self._since = int(want), float(t[i])
            if t[i] - self._since >= self.min_duration_s - 1e-12:
                changes.append((float(t[i]), i, self.state, int(want)))
                self.state = int(want)
                self._since = None
        return changes


@dataclass
class Decimator:
    """Of every ``1/rate_hz`` interval of the grid, the one sample with the highest outer edge.

    Works across chunks: the last interval of a chunk is held back until a later chunk (or
    :meth:`flush`) completes it, so each interval gives exactly one output line.
    """

    rate_hz: float = 10.0
    _held: dict | None = None

    def push(self, block: Block) -> list[dict]:
        """The picks of the intervals this block completes, as records."""
        if block.t.size == 0:
            return []
        bins = np.floor(block.t * self.rate_hz + 1e-9).astype(np.int64)
        score = np.where(block.valid, block.outer, -np.inf)
        starts = np.flatnonzero(np.diff(np.concatenate([[bins[0] - 1], bins])))
        best = np.maximum.reduceat(score, starts)
        out = []
        for k, a in enumerate(starts):
            b = starts[k + 1] if k + 1 < starts.size else bins.size
            i = a + int(np.argmax(score[a:b]))
            rec = {"key": (block.epoch, int(bins[a])), "score": float(best[k]), "t": float(block.t[i]),
                   "D_hat": float(block.D_hat[i]), "lo": float(block.lo[i]), "hi": float(block.hi[i]),
                   "valid": bool(block.valid[i]), "epoch": block.epoch}
            if self._held is not None and self._held["key"] == rec["key"]:
                if self._held["score"] >= rec["score"]:
                    rec = self._held
                self._held = None
            if self._held is not None:
                out.append(self._held)
                self._held = None
            if k + 1 < starts.size:
                out.append(rec)
            else:
                self._held = rec
        return out

    def flush(self) -> list[dict]:
        held, self._held = self._held, None
        return [held] if held is not None else []
