"""Peak memory of whole runs on long logs: `fieldtest run` (reports on) and `fieldtest predict`.

Run with ``make bench-memory``. It simulates one-, eight- and 24-hour field runs (both logs,
CSV, 260 Hz, about 190 MB of CSV per hour) and measures, each in a fresh child process that
reads its own peak resident set size (``ru_maxrss``) when it ends:

- ``fieldtest run`` with the default ``pipeline.memory_mb`` (1024), reports and PDF on;
- ``fieldtest predict`` on the 24-hour posture log alone, with the one-hour run's coefficients;
- the one-hour run in blocks of about 30 s (``pipeline.memory_mb=256``) against the same run
  held whole (``pipeline.memory_mb=65536``): every results.json number must agree to 1e-9
  relative, and the peaks and exceedances must be identical.

The simulator holds the whole record in memory (about 0.45 GB per simulated hour, so 11 GB
for 24 hours); ``--data DIR`` keeps the simulated logs for the next invocation. The bench
process itself stays small, because Linux carries a process's peak across ``fork``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

SIMULATE = """
import sys
from pathlib import Path
from fieldtest.runner.simulate import simulate_to
from fieldtest.sim.scenario import Scenario
simulate_to(Scenario(run_id=sys.argv[3], case="field", duration_s=float(sys.argv[1]), seed=2, deflections=True,
                     artefacts={"pulse": True, "gaps": 20, "spikes": 20}), Path(sys.argv[2]), fmt="csv")
"""

MEASURE = """
import resource, sys
from fieldtest.cli.main import cli
try:
    cli(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)
sys.exit(code)
"""


def simulate(hours: float, data: Path) -> Path:
    run = data / f"H{hours:g}"
    if not (run / "run.toml").is_file():
        subprocess.run([sys.executable, "-c", SIMULATE, str(hours * 3600), str(data), run.name], check=True)
    return run


def measure(*args: str) -> tuple[float, float]:
    """Peak RSS (MB) and wall time (s) of one fieldtest command in a fresh process."""
    t = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", MEASURE, *args], capture_output=True, text=True)
    elapsed = time.perf_counter() - t
    if done.returncode:
        raise SystemExit(f"fieldtest {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}")
    return int(done.stderr.strip().splitlines()[-1]) / 1024, elapsed


def data_mb(out: Path) -> float:
    import pyarrow.parquet as pq

    total = 0.0
    for name in ("wheelset", "posture"):
        path = out / "ingest" / f"{name}.parquet"
        if path.is_file():
            meta = pq.read_metadata(path)
            total += meta.num_rows * meta.num_columns * 8 / 1e6
    return total


def posture_only(run: Path) -> Path:
    """The run's posture log as a service train would have it: a run folder without the wheelset."""
    folder = run.parent / f"{run.name}-posture"
    folder.mkdir(exist_ok=True)
    config = tomllib.loads((run / "run.toml").read_text())
    posture = config["sources"]["posture"]
    link = folder / posture["file"]
    if link.is_symlink():
        link.unlink()
    if not link.exists():
        os.link(run / posture["file"], link)  # a hard link: fieldtest refuses a symbolic link out of the run folder
    lines = [f"run_id = \"{folder.name}\"", f"leeward_side = \"{config['leeward_side']}\"", "",
             "[sources.posture]", f"format = \"{posture['format']}\"", f"file = \"{posture['file']}\"",
             f"time = \"{posture['time']}\""]
    for signal, channel in posture["channels"].items():
        lines += ["", f"[sources.posture.channels.{signal}]", f"column = \"{channel['column']}\"",
                  f"unit = \"{channel['unit']}\""]
    (folder / "run.toml").write_text("\n".join(lines) + "\n")
    return folder


def differences(a, b, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys differ"]
        return [d for k in a if k not in ("provenance", "generated") for d in differences(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} against {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in differences(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        ok = a == b or (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9 * max(abs(a), abs(b))
        return [] if ok else [f"{path}: {a!r} against {b!r}"]
    return [] if a == b else [f"{path}: {a!r} against {b!r}"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hours", type=float, nargs="+", default=[1.0, 8.0, 24.0])
    parser.add_argument("--data", type=Path, default=Path("/tmp/fieldtest-bench-memory"),
                        help="where the simulated logs are kept between invocations")
    args = parser.parse_args()
    args.data.mkdir(parents=True, exist_ok=True)
    rows, failures = [], []
    print("| log | CSV (GB) | data as float64 (GB) | peak RSS of `fieldtest run` (MB) | peak / data | wall (s) |")
    print("|---|---:|---:|---:|---:|---:|")
    for hours in args.hours:
        run = simulate(hours, args.data)
        out = args.data / "out" / run.name
        peak, wall = measure("run", str(run), "--out", str(out), "--force")
        data = data_mb(out / run.name)
        csv_gb = sum(p.stat().st_size for p in run.glob("*.csv")) / 1e9
        rows.append({"hours": hours, "peak_mb": peak, "wall_s": wall})
        print(f"| {hours:g} h | {csv_gb:.2f} | {data / 1e3:.2f} | {peak:,.0f} | {peak / data:.2f} | {wall:.0f} |",
              flush=True)
    longest = max(args.hours)
    coefficients = args.data / "out" / f"H{min(args.hours):g}" / "coefficients.json"
    service = posture_only(args.data / f"H{longest:g}")
    peak, wall = measure("predict", str(service), "--coefficients", str(coefficients), "--out",
                         str(args.data / "out" / service.name))
    print(f"\n`fieldtest predict` on the {longest:g}-hour posture log alone: peak RSS {peak:,.0f} MB, {wall:.0f} s")
    if len(rows) >= 2:
        a, b = rows[-2], rows[-1]
        print(f"from {a['hours']:g} h to {b['hours']:g} h: peak RSS {a['peak_mb']:,.0f} → {b['peak_mb']:,.0f} MB; "
              f"wall time per hour {a['wall_s'] / a['hours']:.1f} → {b['wall_s'] / b['hours']:.1f} s")

    hour = simulate(1.0, args.data)
    for memory in (256, 65536):
        measure("run", str(hour), "--out", str(args.data / "blocks" / str(memory)), "--force",
                "--set", f"pipeline.memory_mb={memory}", "--set", "report.pdf=false")
    small, whole = (json.loads((args.data / "blocks" / m / hour.name / "results.json").read_text())
                    for m in ("256", "65536"))
    failures = differences(small, whole)
    def events(r):  # which samples: the grid times of the peaks and of each exceedance's ends
        return ([p["time_s"] for p in r["peaks"]],
                [(e["index"], e["start_s"], e["end_s"]) for e in r["safety"]["exceedances"]])

    same_events = events(small) == events(whole)
    print(f"\none hour in blocks of about 30 s against held whole: {len(failures)} results.json number(s) differ by "
          f"more than 1e-9 relative; the {len(small['peaks'])} peaks and {len(small['safety']['exceedances'])} "
          f"exceedances are {'the same samples' if same_events else 'NOT the same samples'}")
    for line in failures[:20]:
        print("DIFFERS", line)
    return 1 if failures or not same_events else 0


if __name__ == "__main__":
    sys.exit(main())
