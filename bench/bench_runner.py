"""Runner benchmarks: a warm re-run against the cold run, and --jobs 2 against --jobs 1.

Run with ``make bench-runner``. Uses an 8-run simulated campaign (60 s runs at 260 Hz). Each
timing is the whole ``fieldtest run`` command in a fresh process, as a user starts it
(imports and pool start-up included); --jobs 1 and --jobs 2 alternate, and each figure is
the median of REPEATS. The machine is shared, so read ratios, not seconds. With --capacity,
each round also runs two --jobs 1 commands at once (into two folders): 2 × (--jobs 1) / (the
pair) is what the machine gives two whole processes that each run their libraries' thread
pools at one thread per core (a --jobs 2 worker runs them at its share of the cores).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fieldtest.runner.simulate import simulate_to
from fieldtest.sim.scenario import Scenario

sys.path.insert(0, str(Path(__file__).parent))
from _timing import command_env, median_time  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--duration-s", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--pdf", action="store_true", help="include the PDF reports")
    parser.add_argument("--capacity", action="store_true",
                        help="also time two --jobs 1 commands at once: what two whole processes get from this machine")
    args = parser.parse_args()
    env = command_env(Path(__file__).resolve().parent.parent / "src")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for i in range(args.runs):
            simulate_to(Scenario(run_id=f"R{i:02d}", case="AB"[i % 2], duration_s=args.duration_s, seed=i,
                                 artefacts={"pulse": True}), root / "raw", fmt="csv")
        out = root / "out"

        def fieldtest_run(into: Path, jobs: int) -> list[str]:
            return [sys.executable, "-m", "fieldtest", "run", str(root / "raw"), "--out", str(into), "--jobs",
                    str(jobs), "--json", *([] if args.pdf else ["--set", "report.pdf=false"])]

        def command(jobs: int, *, cold: bool = True) -> float:
            if cold:
                shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            subprocess.run(fieldtest_run(out, jobs), env=env, check=True, capture_output=True)
            return time.perf_counter() - t

        def pair() -> float:
            """Two cold --jobs 1 commands at once, into two folders: what the machine gives two processes."""
            procs, t = [], time.perf_counter()
            for k in (1, 2):
                shutil.rmtree(root / f"pair{k}", ignore_errors=True)
                procs.append(subprocess.Popen(fieldtest_run(root / f"pair{k}", 1), env=env,
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            for p in procs:
                if p.wait():
                    raise SystemExit("a --jobs 1 command of the pair failed")
            return time.perf_counter() - t

        times: dict[int | str, list[float]] = {1: [], 2: [], "pair": []}
        for _ in range(args.repeats):
            for jobs in (1, 2):
                times[jobs].append(command(jobs))
            if args.capacity:
                times["pair"].append(pair())
        warm = median_time(lambda: command(1, cold=False), args.repeats)
    t1, t2 = statistics.median(times[1]), statistics.median(times[2])
    print(f"{args.runs} runs of {args.duration_s:g} s, reports {'with' if args.pdf else 'without'} PDF, "
          f"median of {args.repeats}")
    print(f"cold run, --jobs 1     {t1:8.2f} s   ({min(times[1]):.2f}–{max(times[1]):.2f})")
    print(f"cold run, --jobs 2     {t2:8.2f} s   ({min(times[2]):.2f}–{max(times[2]):.2f})   speed-up {t1 / t2:.2f}x")
    if times["pair"]:
        # two independent commands share nothing but the machine (each runs a thread per core
        # in its libraries' pools): what two whole processes get from it
        tp = statistics.median(times["pair"])
        print(f"two --jobs 1 at once   {tp:8.2f} s   ({min(times['pair']):.2f}–{max(times['pair']):.2f})   "
              f"two processes at once {2 * t1 / tp:.2f}x")
    print(f"warm re-run, unchanged {warm:8.2f} s   {warm / t1:.1%} of the cold run")


if __name__ == "__main__":
    main()
