"""The live monitor on a simulated day: how many times faster than real time, and its memory.

A synthetic 260 Hz posture log (car-body sway, gusts, sensor noise, a gap now and then) is
fed to the monitor's session one second of log at a time, as a logger polled once a second
would deliver it, for ``--hours`` (default 24). Everything the live monitor does runs: the
causal estimator, the alarm states, the 10 Hz output lines (serialised to JSON, then
dropped). Printed per simulated hour: the speed against real time and the process's
resident memory. One core: the BLAS and OpenMP pools are held to one thread.

    python bench/bench_monitor.py --hours 24
"""

from __future__ import annotations

import argparse
import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import resource  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

FS = 260.0
COEF = {"schema": "fieldtest.coefficients/1", "model": "D3", "C_per_deg": 0.06, "E_per_m": 4.0, "j": -0.03,
        "se": {"C_per_deg": 0.0005, "E_per_m": 0.05}, "prediction_interval": {"q025": -0.02, "q975": 0.02},
        "filter": {"cutoff_hz": 2.0}}


class SyntheticDay:
    """One second of posture per poll, on a logger clock that runs from 0."""

    start = None

    def __init__(self, seconds: int, seed: int = 1) -> None:
        from fieldtest.io.follow import Samples

        self.Samples, self.seconds, self.k = Samples, seconds, 0
        self.rng = np.random.default_rng(seed)
        self.base = np.arange(int(FS)) / FS

    def poll(self):
        t = self.k + self.base
        self.k += 1
        gust = 0.7 * np.exp(-(((t % 900.0) - 450.0) / 6.0) ** 2)  # a gust every 15 minutes
        D = 0.2 + gust + 0.03 * np.sin(2 * np.pi * 0.5 * t)
        lateral = 0.02 * D + 0.001 * self.rng.standard_normal(t.size)
        roll = (D + 0.03 - 4.0 * lateral) / 0.06 + 0.02 * self.rng.standard_normal(t.size)
        if self.k % 3600 == 0:  # a dropped stretch once an hour
            t, roll, lateral = t[:100], roll[:100], lateral[:100]
        return self.Samples(t, {"roll": roll, "lateral": lateral})

    @property
    def done(self) -> bool:
        return self.k >= self.seconds

    def close(self) -> None:
        pass


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def main() -> None:
    from fieldtest.io.runconfig import parse_run_config
    from fieldtest.runner.monitor import MonitorSettings, Session, estimator_for

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hours", type=float, default=24.0)
    args = parser.parse_args()
    config = parse_run_config('leeward_side = "right"\n[sources.posture]\nformat = "csv"\nfile = "p.csv"\n'
                              'time = "t"\n[sources.posture.channels.roll]\ncolumn = "r"\nunit = "deg"\n'
                              '[sources.posture.channels.lateral]\ncolumn = "y"\nunit = "m"\n')
    settings = MonitorSettings()
    seconds = int(args.hours * 3600)
    feed = SyntheticDay(seconds)
    lines = [0]

    def emit(line: str) -> None:
        lines[0] += 1

    session = Session(feed, estimator_for(COEF, config, settings, file="bench"), config, settings, emit)
    print(f"{args.hours:g} simulated hours of 260 Hz posture, one second of log per poll, one core\n")
    print("| simulated hour | speed (× real time) | RSS (MB) |")
    print("|---:|---:|---:|")
    t0 = t_hour = time.perf_counter()
    rss = []
    while not feed.done:
        session.step()
        if feed.k % 3600 == 0:
            now = time.perf_counter()
            rss.append(_rss_mb())
            hour = feed.k // 3600
            if hour in (1, 2, 4, 8, 12, 16, 20, 24) or feed.done:
                print(f"| {hour} | {3600 / (now - t_hour):.0f} | {rss[-1]:.0f} |")
            t_hour = now
    total = time.perf_counter() - t0
    rss.append(_rss_mb())
    summary = session.finish()
    print(f"\nwhole run: {seconds / total:.0f}× real time ({total:.0f} s for {args.hours:g} h); "
          f"{lines[0]:,} output lines, {len(summary['events'])} state changes; resident memory "
          f"{min(rss):.0f}–{max(rss):.0f} MB over the run "
          f"(peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3:.0f} MB)")


if __name__ == "__main__":
    main()
