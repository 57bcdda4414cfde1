"""Throughput of each stage on a simulated one-hour run (about 936,000 samples per channel),
beside the floor a library call sets for the same work.

Run with ``make bench``. The machine is shared and noisy: each timing is the median of
REPEATS runs; read the ratios.
"""

from __future__ import annotations

import argparse
import sys
import statistics
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_time  # noqa: E402

import numpy as np




def main() -> None:
    import polars as pl
    from scipy import fft as sp_fft
    from scipy import signal as sp_signal

    from fieldtest.runner.lock import RunLock
    from fieldtest.runner.registry import STAGES
    from fieldtest.runner.run import process_run
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scn = Scenario(run_id="HOUR", case="field", duration_s=args.duration_s, seed=1, deflections=True,
                       artefacts={"pulse": True, "gaps": 40, "spikes": 40})
        run_dir = simulate_to(scn, root / "raw", fmt="csv")
        n = int(args.duration_s * 260)
        # each repeat runs every stage through the runner, which times them in the lock record
        samples = {s.name: [] for s in STAGES}
        for _ in range(args.repeats):
            process_run(run_dir, root / "out", force=True)
            for name, entry in RunLock(root / "out" / "HOUR").stages.items():
                samples[name].append(entry["seconds"])
        stage_t = {name: statistics.median(v) for name, v in samples.items()}

        files = [run_dir / "wheelset.csv", run_dir / "posture.csv"]
        floors = {
            "ingest": ("polars read_csv of both logs",
                       median_time(lambda: [pl.read_csv(f) for f in files], args.repeats)),
            "filter": ("sosfiltfilt, the same 9 channels",
                       median_time(lambda: sp_signal.sosfiltfilt(sp_signal.butter(4, 2.0, fs=260.0, output="sos"),
                                                                 np.random.default_rng(0).standard_normal((9, n)),
                                                                 axis=-1), args.repeats)),
            "spectrum": ("rfft of 5 signals (next_fast_len)",
                         median_time(lambda: sp_fft.rfft(np.random.default_rng(0).standard_normal(
                             (5, sp_fft.next_fast_len(n, real=True))), axis=-1), args.repeats)),
        }
        mb = sum(f.stat().st_size for f in files) / 1e6

    print(f"{args.duration_s:g} s run, {n:,} samples per channel on the grid, {mb:.0f} MB of CSV; "
          f"median of {args.repeats}\n")
    print("| stage | median (s) | samples/s | floor | floor (s) | stage / floor |")
    print("|---|---:|---:|---|---:|---:|")
    for name, t in stage_t.items():
        floor = floors.get(name)
        extra = f"{floor[0]} | {floor[1]:.3f} | {t / floor[1]:.1f}" if floor else " | | "
        print(f"| {name} | {t:.3f} | {n / t:,.0f} | {extra} |")
    analysis = sum(t for k, t in stage_t.items() if k != "report")
    print(f"\nend to end without reports: {analysis:.2f} s ({n / analysis:,.0f} samples/s)")
    print(f"end to end with reports:    {analysis + stage_t['report']:.2f} s "
          f"(report {stage_t['report']:.2f} s = {stage_t['report'] / analysis:.2f} of the analysis)")
    print(f"ratio of end to end without reports to the CSV-parse floor: {analysis / floors['ingest'][1]:.2f}x")


if __name__ == "__main__":
    main()
