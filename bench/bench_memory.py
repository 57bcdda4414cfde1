"""Peak memory of ingest on long CSV logs, against the size of the same data as float64.

Run with ``make bench-memory`` (one and eight hours; the eight-hour log is about 1.5 GB of
CSV and takes a few minutes to simulate). A one-minute log gives the fixed part: the
imported libraries and the CSV parser's buffers.

Each log is simulated in one child process and ingested in another, which reads its own
peak resident set size (``ru_maxrss``) when it ends. The bench process itself stays small:
Linux carries a process's peak across ``fork`` and ``exec``, so a child forked from a
process that had just simulated eight hours would report the simulator's memory.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIMULATE = """
import sys
from pathlib import Path
from fieldtest.runner.simulate import simulate_to
from fieldtest.sim.scenario import Scenario
simulate_to(Scenario(run_id="LONG", case="field", duration_s=float(sys.argv[1]), seed=2, deflections=True,
                     artefacts={"pulse": True}), Path(sys.argv[2]), fmt="csv")
"""

INGEST = """
import resource, sys
from fieldtest.cli.main import cli
try:
    cli(["ingest", sys.argv[1], "--out", sys.argv[2]])
except SystemExit as exc:
    code = exc.code
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
sys.exit(code)
"""


def measure(seconds: float, root: Path) -> dict:
    import pyarrow.parquet as pq

    raw, out = root / "raw", root / "out"
    subprocess.run([sys.executable, "-c", SIMULATE, str(seconds), str(raw)], check=True)
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", INGEST, str(raw / "LONG"), str(out)],
                          check=True, capture_output=True, text=True)
    elapsed = time.perf_counter() - t
    data_mb = 0.0
    for name in ("wheelset", "posture"):
        meta = pq.read_metadata(out / "LONG" / "ingest" / f"{name}.parquet")
        data_mb += meta.num_rows * meta.num_columns * 8 / 1e6
    return {"csv_mb": sum(p.stat().st_size for p in (raw / "LONG").glob("*.csv")) / 1e6, "data_mb": data_mb,
            "peak_mb": int(done.stderr.strip().splitlines()[-1]) / 1024, "seconds": elapsed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--hours", type=float, nargs="+", default=[1.0, 8.0])
    parser.add_argument("--json", action="store_true", help="print the rows as JSON too")
    args = parser.parse_args()
    rows = []
    print("| log | CSV (MB) | data as float64 (MB) | peak RSS of ingest (MB) | peak / data | ingest (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for label, seconds in [("1 min", 60.0), *((f"{h:g} h", h * 3600) for h in args.hours)]:
        with tempfile.TemporaryDirectory() as tmp:
            row = {"log": label, **measure(seconds, Path(tmp))}
        rows.append(row)
        print(f"| {label} | {row['csv_mb']:,.0f} | {row['data_mb']:,.0f} | {row['peak_mb']:,.0f} | "
              f"{row['peak_mb'] / row['data_mb']:.2f} | {row['seconds']:.1f} |", flush=True)
    if len(rows) >= 3:
        (_, fixed), (a, b) = (rows[0]["log"], rows[0]["peak_mb"]), (rows[-2], rows[-1])
        slope = (b["peak_mb"] - a["peak_mb"]) / (b["data_mb"] - a["data_mb"])
        print(f"\n1 min log (mostly the libraries): {fixed:,.0f} MB; growth between {a['log']} and {b['log']}: "
              f"{slope:.2f} MB per MB of float64 data")
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
