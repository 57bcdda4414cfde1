"""The live monitor's loop: follow the posture log, estimate D̂ causally, emit lines and events.

One :class:`Session` owns a feed (a followed log, :class:`fieldtest.io.follow.LogFeed`, or a
recorded run, :class:`ReplayFeed`), the causal estimator, the alarm and the decimator
(:mod:`fieldtest.core.monitor`). Each :meth:`step`
reads what the logger wrote since the last one and emits, for every output interval, a JSON
record with the time on the logger's clock and as UTC, D̂, its band and the state; every
state change is an event. What the session keeps is bounded: the estimator's filter state,
the alarm's, the ten highest peaks (one per gust) and the last events.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import statistics
import subprocess
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fieldtest.core import indices
from fieldtest.core.band import Band
from fieldtest.core.models import MODELS
from fieldtest.core.monitor import STATES, Alarm, Decimator, Estimator, filter_delay_s
from fieldtest.errors import ConfigError
from fieldtest.io.follow import Samples
from fieldtest.io.runconfig import RunConfig
from fieldtest.stages.params import FilterParams, FitParams, SyncParams
from fieldtest.stages.predict import check_coefficients

MAX_PEAKS = 10
PEAK_SEPARATION_S = FitParams().peak_separation_s  # one peak per gust, as the batch peaks
MAX_EVENTS = 1000
LATENCY_WINDOW = 10_000


@dataclass
class MonitorSettings:
    rate_hz: float = 10.0  # output lines per second
    settle_s: float = 1.0  # invalid after each filter restart
    states: Alarm = field(default_factory=Alarm)  # the levels, hysteresis and minimum duration


def estimator_for(coefficients: dict, config: RunConfig, settings: MonitorSettings, *, file: str) -> Estimator:
    """The causal estimator for a coefficients.json and the run.toml of the logger's source."""
    spec = MODELS[coefficients.get("model", "D3")]
    if spec.name != "D3":
        raise ConfigError(f"the monitor estimates D3 from posture alone; these coefficients are {spec.name}", file=file)
    coef = check_coefficients(coefficients, file=file)
    sync, filt = SyncParams(), FilterParams()
    band = Band.from_dict(coefficients["prediction_band"]) if "prediction_band" in coefficients else None
    pi = coefficients["prediction_interval"]
    return Estimator(spec, coef, band, (float(pi["q025"]), float(pi["q975"])), coefficients.get("se", {}),
                     sfreq_hz=sync.grid_rate_hz, cutoff_hz=coefficients.get("filter", {}).get("cutoff_hz",
                                                                                             filt.cutoff_hz),
                     order=filt.order, max_gap_samples=sync.max_gap_samples,
                     settle_s=settings.settle_s, despike_half_window=sync.despike_half_window,
                     despike_n_sigma=sync.despike_n_sigma,
                     despike_floor={"roll_deg": sync.despike_min_deg, "lateral_m": sync.despike_min_m})


@dataclass
class Session:
    """One monitor: ``emit`` gets each JSON line (records and events), ``on_alarm`` each alarm event."""

    feed: object  # poll() → Samples, start, done, close()
    estimator: Estimator
    config: RunConfig
    settings: MonitorSettings
    emit: Callable[[str], None]
    on_alarm: str | None = None
    clock: Callable[[], float] = time.time
    coefficients_warning: str | None = None
    alarm: Alarm = field(init=False)
    decimator: Decimator = field(init=False)
    started: float = field(init=False)
    counts: dict = field(default_factory=lambda: {"samples": 0, "records": 0, "bad_lines": 0, "clock_resets": 0,
                                                  "rotations": 0, "truncations": 0, "files": 0})
    time_in_state: dict = field(default_factory=lambda: dict.fromkeys(STATES, 0.0))
    invalid_s: float = 0.0
    events: deque = field(default_factory=lambda: deque(maxlen=MAX_EVENTS))  # the latest; all are in the output
    peaks: list = field(default_factory=list)  # (band edge, epoch, line) of the highest, one per gust
    latency: deque = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    rate: deque = field(default_factory=lambda: deque(maxlen=64))  # (wall time, samples) for the data rate
    last: dict | None = None
    _anchor: dict = field(default_factory=dict)  # epoch → UTC seconds minus logger seconds

    def __post_init__(self) -> None:
        self.alarm = dataclasses.replace(self.settings.states)
        self.decimator = Decimator(self.settings.rate_hz)
        self.started = self.clock()

    @property
    def filter_delay_s(self) -> float:
        e = self.estimator
        return filter_delay_s(sfreq_hz=e.sfreq_hz, cutoff_hz=e.cutoff_hz, order=e.order)

    def _utc(self, epoch: int, t: float, arrival: float) -> str:
        if epoch not in self._anchor:
            start = self.feed.start if epoch == 0 else None
            if start is not None:
                zone = self.config.timezone_of("posture")
                stamp = start if start.tzinfo else start.replace(tzinfo=zone)
                self._anchor[epoch] = stamp.timestamp()
            else:  # no start stamp, or the logger restarted: anchored to when its first sample arrived
                self._anchor[epoch] = arrival - t
        return dt.datetime.fromtimestamp(self._anchor[epoch] + t, dt.UTC).isoformat(timespec="milliseconds")

    def step(self) -> int:
        """Read, estimate, emit; returns the number of samples read."""
        got = self.feed.poll()
        arrival = self.clock()
        for note in got.notes:
            key = "rotations" if note == "rotated" else "truncations" if note == "truncated" else "files"
            self.counts[key] += 1
            self._event({"event": "source", "what": note})
        t, cols = got.t, got.columns
        self.counts["bad_lines"] += got.bad_lines
        if not t.size:
            return 0
        self.counts["samples"] += int(t.size)
        self.rate.append((arrival, int(t.size)))
        internal = indices.leeward_frame({"roll_deg": cols["roll"], "lateral_m": cols["lateral"]},
                                         self.config.leeward_side)
        epoch_before = self.estimator.epoch
        for block in self.estimator.push(t, internal):
            if block.epoch != epoch_before:
                self.counts["clock_resets"] += block.epoch - epoch_before
                self._event({"event": "clock_reset", "t": float(block.t[0]) if block.t.size else None})
                epoch_before = block.epoch
            self._block(block, arrival)
        return int(t.size)

    def _block(self, block, arrival: float) -> None:
        if not block.t.size:
            return
        dt_grid = 1.0 / self.estimator.sfreq_hz
        changes = self.alarm.update(block.t, block.outer, block.valid)
        # time in each state, sample by sample between the changes
        state_before = changes[0][2] if changes else self.alarm.state
        bounds = [0, *[c[1] for c in changes], block.t.size]
        states = [state_before, *[c[3] for c in changes]]
        for (a, b), st in zip(zip(bounds[:-1], bounds[1:], strict=True), states, strict=True):
            self.time_in_state[STATES[st]] += float(np.count_nonzero(block.valid[a:b])) * dt_grid
        self.invalid_s += float(np.count_nonzero(~block.valid)) * dt_grid
        for t_change, i, old, new in changes:
            ev = {"event": "state", "from": STATES[old], "to": STATES[new], "t": t_change, "epoch": block.epoch,
                  "utc": self._utc(block.epoch, t_change, arrival), "D_hat": float(block.D_hat[i]),
                  "band": [float(block.lo[i]), float(block.hi[i])]}
            self._event(ev)
            if new == 2 and self.on_alarm:
                _run_hook(self.on_alarm, ev)
        now = self.clock()
        for rec in self.decimator.push(block):
            self._record(rec, arrival, now)

    def _record(self, rec: dict, arrival: float, now: float) -> None:
        line = {"t": round(rec["t"], 6), "utc": self._utc(rec["epoch"], rec["t"], arrival),
                "D_hat": rec["D_hat"] if rec["valid"] else None,
                "band": [rec["lo"], rec["hi"]] if rec["valid"] else None,
                "state": STATES[self.alarm.state], "valid": rec["valid"]}
        self.emit(json.dumps(line))
        self.counts["records"] += 1
        self.latency.append(now - arrival)
        self.last = line
        if rec["valid"]:
            self._peak(rec["score"], rec["epoch"], line)  # the band's outer edge

    def _peak(self, edge: float, epoch: int, line: dict) -> None:
        """Keep the MAX_PEAKS highest band edges, at most one per PEAK_SEPARATION_S (one per gust)."""
        near = [p for p in self.peaks if p[1] == epoch and abs(p[2]["t"] - line["t"]) < PEAK_SEPARATION_S]
        if near:
            if edge > near[0][0]:
                self.peaks[self.peaks.index(near[0])] = (edge, epoch, line)
        elif len(self.peaks) < MAX_PEAKS:
            self.peaks.append((edge, epoch, line))
        else:
            low = min(range(len(self.peaks)), key=lambda i: self.peaks[i][0])
            if edge > self.peaks[low][0]:
                self.peaks[low] = (edge, epoch, line)

    def _event(self, ev: dict) -> None:
        self.events.append(ev)
        self.emit(json.dumps(ev))

    def finish(self) -> dict:
        """Flush the last output interval; the summary of the whole session."""
        now = self.clock()
        for rec in self.decimator.flush():
            self._record(rec, now, now)
        lat = list(self.latency)
        peaks = [dict(p[2]) for p in sorted(self.peaks, key=lambda p: -p[0])]
        events = [dict(e) for e in self.events if e["event"] == "state"]
        measured = getattr(self.feed, "measured_D", None)
        if measured is not None:  # a replay with its wheelset log: D̂ beside the measured D
            for item in (*peaks, *events):
                item["D_measured"] = measured(item["t"])
        return {
            "schema": "fieldtest.monitor-summary/1",
            "seconds": now - self.started,
            "counts": self.counts,
            "time_in_state_s": self.time_in_state,
            "invalid_s": self.invalid_s,
            "filter_restarts": self.estimator.restarts,
            "events": events,
            "source_events": [e for e in self.events if e["event"] != "state"],
            "peaks": peaks,
            "latency_s": {"median": statistics.median(lat) if lat else None, "max": max(lat) if lat else None,
                          "what": "from reading a chunk of the log to writing its D̂ lines; the logger's write "
                                  "to our read adds up to one poll interval"},
            "filter_delay_s": self.filter_delay_s,
            "coefficients_warning": self.coefficients_warning,
        }

    def data_rate_hz(self) -> float:
        if len(self.rate) < 2:
            return 0.0
        span = self.rate[-1][0] - self.rate[0][0]
        return sum(n for _, n in list(self.rate)[1:]) / span if span > 0 else 0.0


def _run_hook(command: str, event: dict) -> None:
    """Run ``command`` (a local program, through the shell) with the event as JSON on stdin, in the background."""

    def go() -> None:
        try:
            subprocess.run(command, shell=True, input=json.dumps(event).encode(), timeout=30, check=False,
                           stdout=subprocess.DEVNULL)
        except (OSError, subprocess.TimeoutExpired):
            pass

    threading.Thread(target=go, name="fieldtest-on-alarm", daemon=True).start()


class ReplayFeed:
    """A recorded run's posture log, released as its logger wrote it, ``speed`` times faster.

    The log is read by ingest, in a temporary store, so every format and run.toml key that
    ``fieldtest run`` reads works here; the samples are then released by their own time, so
    gaps and jitter come out as they were recorded. With the run's wheelset log, the
    measured D is kept (on the posture clock, through sync) to set beside the monitor's D̂.
    """

    def __init__(self, run_dir: Path, config: RunConfig, *, speed: float, clock: Callable[[], float]) -> None:
        import tempfile

        from fieldtest.core.signals import TIME_COLUMN
        from fieldtest.io.store import read_json
        from fieldtest.io.tables import read_table
        from fieldtest.runner.run import process_run
        from fieldtest.stages.params import IngestParams, Params

        self.speed, self.clock = speed, clock
        stages = ("ingest", "sync") if "wheelset" in config.sources else ("ingest",)
        with tempfile.TemporaryDirectory(prefix="fieldtest-replay-") as tmp:
            params = Params(ingest=IngestParams(only=None if "wheelset" in config.sources else ("posture",)))
            outcome = process_run(run_dir, Path(tmp), stages=stages, params=params)
            root = Path(tmp) / outcome.run_id
            if not (root / "ingest" / "posture.parquet").is_file():
                why = outcome.errors[0]["message"] if outcome.errors else "no posture log"
                raise ConfigError(f"cannot be replayed: {why}", file=str(run_dir))
            posture, meta = read_table(root / "ingest" / "posture.parquet", [TIME_COLUMN, "roll_deg", "lateral_m"])
            self.measured = None
            if (root / "sync" / "aligned.parquet").is_file():
                aligned, _ = read_table(root / "sync" / "aligned.parquet", [TIME_COLUMN, "D", "valid"])
                sync = read_json(root / "sync" / "summary.json")["results"]["sync"]
                self.measured = (aligned[TIME_COLUMN], np.where(aligned["valid"].astype(bool), aligned["D"], np.nan),
                                 float(sync["offset_s"]), float(sync["drift_ppm"]))
        self.t = posture[TIME_COLUMN]
        self.cols = {"roll": posture["roll_deg"], "lateral": posture["lateral_m"]}
        start = meta.get("start")
        self.start = dt.datetime.fromisoformat(start) if isinstance(start, str) else None
        self.pos, self.wall0 = 0, None

    def poll(self) -> Samples:
        now = self.clock()
        if self.wall0 is None:
            self.wall0 = now
        end = int(np.searchsorted(self.t, self.t[0] + (now - self.wall0) * self.speed, side="right"))
        a, self.pos = self.pos, max(self.pos, end)
        return Samples(self.t[a:self.pos], {k: v[a:self.pos] for k, v in self.cols.items()})

    def measured_D(self, t_posture: float) -> float | None:
        """The wheelset's D at a time on the posture clock, or None without a wheelset log."""
        if self.measured is None:
            return None
        t, D, offset, drift = self.measured
        value = float(np.interp(offset + (1 + drift * 1e-6) * t_posture, t, D, left=np.nan, right=np.nan))
        return value if np.isfinite(value) else None

    @property
    def done(self) -> bool:
        return self.pos >= self.t.size

    def close(self) -> None:
        pass
