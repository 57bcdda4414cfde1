"""Runner benchmarks: a warm re-run against the cold run, and --jobs 2 against --jobs 1.

Run with ``make bench-runner``. Uses an 8-run simulated campaign (60 s runs at 260 Hz).
Each timing is the median of REPEATS; the machine is shared, so read ratios, not seconds.
"""

from __future__ import annotations

import argparse
import sys
import shutil
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_time  # noqa: E402

from fieldtest.runner.run import process_campaign
from fieldtest.runner.simulate import simulate_to
from fieldtest.sim.scenario import Scenario
from fieldtest.stages.params import Params, ReportParams




def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pdf", action="store_true", help="include the PDF reports")
    args = parser.parse_args()
    params = Params(report=ReportParams(pdf=args.pdf))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for i in range(args.runs):
            simulate_to(Scenario(run_id=f"R{i:02d}", case="AB"[i % 2], duration_s=args.duration_s, seed=i,
                                 artefacts={"pulse": True}), root / "raw", fmt="csv")
        out = root / "out"

        def cold(jobs: int):
            def go():
                shutil.rmtree(out, ignore_errors=True)
                process_campaign(root / "raw", out, params=params, jobs=jobs)
            return go

        t1 = median_time(cold(1), args.repeats)
        t2 = median_time(cold(2), args.repeats)
        warm = median_time(lambda: process_campaign(root / "raw", out, params=params), args.repeats)
    print(f"{args.runs} runs of {args.duration_s:g} s, reports {'with' if args.pdf else 'without'} PDF, "
          f"median of {args.repeats}")
    print(f"cold run, --jobs 1     {t1:8.2f} s")
    print(f"cold run, --jobs 2     {t2:8.2f} s   speed-up {t1 / t2:.2f}x")
    print(f"warm re-run, unchanged {warm:8.2f} s   {warm / t1:.1%} of the cold run")


if __name__ == "__main__":
    main()
