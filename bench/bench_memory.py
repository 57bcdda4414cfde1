"""Peak memory of ingest on long CSV logs, against the size of the same data as float64.

Run with ``make bench-memory`` (one and eight hours; the eight-hour log is about 1.5 GB of
CSV and takes a few minutes to simulate). Ingest runs as its own process, and its peak
resident set size is read from the operating system.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def measure(hours: float, root: Path) -> tuple[float, float, float, float]:
    import pyarrow.parquet as pq

    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    raw = root / f"raw{hours:g}"
    simulate_to(Scenario(run_id="LONG", case="field", duration_s=hours * 3600, seed=2, deflections=True,
                         artefacts={"pulse": True}), raw, fmt="csv")
    csv_mb = sum(p.stat().st_size for p in (raw / "LONG").glob("*.csv")) / 1e6
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fieldtest.cli", "ingest", str(raw / "LONG"), "--out", str(root / "out"),
                    "--set", "report.pdf=false"], check=True, capture_output=True)
    seconds = time.perf_counter() - t
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    if peak_mb <= before / 1024:
        peak_mb = float("nan")  # an earlier, larger child set the maximum; run one size per call
    data_mb = 0.0
    for name in ("wheelset", "posture"):
        meta = pq.read_metadata(root / "out" / "LONG" / "ingest" / f"{name}.parquet")
        data_mb += meta.num_rows * meta.num_columns * 8 / 1e6
    return csv_mb, data_mb, peak_mb, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--hours", type=float, nargs="+", default=[1.0, 8.0])
    args = parser.parse_args()
    print("| log | CSV (MB) | data as float64 (MB) | peak RSS of ingest (MB) | peak / data | ingest (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for hours in sorted(args.hours):  # smallest first: ru_maxrss of children only grows
        with tempfile.TemporaryDirectory() as tmp:
            csv_mb, data_mb, peak_mb, seconds = measure(hours, Path(tmp))
        print(f"| {hours:g} h | {csv_mb:,.0f} | {data_mb:,.0f} | {peak_mb:,.0f} | {peak_mb / data_mb:.2f} | "
              f"{seconds:.1f} |")


if __name__ == "__main__":
    main()
