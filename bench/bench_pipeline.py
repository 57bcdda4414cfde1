"""Throughput of each stage on a simulated one-hour run (about 936,000 samples per channel).

Run with ``make bench``. The machine is shared and noisy: each stage runs REPEATS times and
the median is reported, in samples per second of the 260 Hz grid.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from fieldtest.io.runconfig import load_run_config
from fieldtest.io.store import RunStore
from fieldtest.runner.registry import STAGES
from fieldtest.runner.simulate import simulate_to
from fieldtest.sim.scenario import Scenario
from fieldtest.stages.base import RunContext
from fieldtest.stages.params import Params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--format", default="csv")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t0 = time.perf_counter()
        scn = Scenario(run_id="HOUR", case="field", duration_s=args.duration_s, seed=1, deflections=True,
                       artefacts={"pulse": True, "gaps": 40, "spikes": 40})
        run_dir = simulate_to(scn, root / "raw", fmt=args.format)
        print(f"simulated {args.duration_s:g} s in {time.perf_counter() - t0:.1f} s ({args.format})")
        ctx = RunContext(run_dir=run_dir, config=load_run_config(run_dir), store=RunStore(root / "out", "HOUR"))
        params = Params()
        n = int(args.duration_s * 260)
        print(f"\n{'stage':<10} {'median s':>9} {'samples/s':>12}   (median of {args.repeats})")
        total = 0.0
        for stage in STAGES:
            times = []
            for _ in range(args.repeats):
                t = time.perf_counter()
                stage.func(ctx, getattr(params, stage.name))
                times.append(time.perf_counter() - t)
            med = statistics.median(times)
            total += med
            print(f"{stage.name:<10} {med:9.3f} {n / med:12.3g}")
        print(f"{'total':<10} {total:9.3f} {n / total:12.3g}")


if __name__ == "__main__":
    main()
