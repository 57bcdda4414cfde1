"""Throughput of each stage on a simulated one-hour run (about 936,000 samples per channel),
beside the floor a library call sets for the same work; then the side-by-side ratios.

Side by side, in each of REPEATS rounds and in this order: ``fieldtest run`` with its
reports (a fresh process and a fresh output folder, like a user's first run), the plain
notebook of ``notebook_baseline.py`` (a fresh process too), the CSV-parse floor (pyarrow
reads both logs) and the run's PDF alone (typesetting the report document that is already
built). Ratios are of medians; the spread is the lowest and highest of the rounds.

Run with ``make bench``. The machine is shared and noisy: read the ratios.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _timing import command_env, median_time  # noqa: E402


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
    print(f"ratio of end to end without reports, in this process, to polars' read_csv of both logs: "
          f"{analysis / floors['ingest'][1]:.2f}x (the target's ratio is the side-by-side one below: the command "
          "against pyarrow's parse)")
    side_by_side(args.duration_s, args.repeats)


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _timed_command(args: list[str], env: dict[str, str], cpu: list[float]) -> float:
    """Wall time of a command; its CPU time (user and system, its threads and children) appended to ``cpu``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = _timed(lambda: subprocess.run(args, env=env, check=True, capture_output=True))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return wall


def _spread(values: list[float]) -> str:
    return f"{statistics.median(values):.2f} | {min(values):.2f}–{max(values):.2f}"


def side_by_side(duration_s: float, repeats: int) -> None:
    """The ratios the speed issue asks for, each pair measured in the same round."""
    import pyarrow.csv as pacsv

    from fieldtest.report.build import render_pdf
    from fieldtest.report.run_report import run_document
    from fieldtest.runner.lock import RunLock
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    here = Path(__file__).parent
    env = command_env(here.parent / "src")
    rows: dict[str, list[float]] = {k: [] for k in ("fieldtest", "analysis", "report", "notebook", "floor", "pdf",
                                                     "fieldtest_cpu", "notebook_cpu")}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scn = Scenario(run_id="HOUR", case="field", duration_s=duration_s, seed=1, deflections=True,
                       artefacts={"pulse": True, "gaps": 40, "spikes": 40})
        run_dir = simulate_to(scn, root / "raw", fmt="csv")
        files = [run_dir / "wheelset.csv", run_dir / "posture.csv"]
        out = root / "out"
        for _ in range(repeats):
            shutil.rmtree(out, ignore_errors=True)
            rows["fieldtest"].append(_timed_command(
                [sys.executable, "-m", "fieldtest", "run", str(run_dir), "--out", str(out), "--json"],
                env, rows["fieldtest_cpu"]))
            stages = RunLock(out / "HOUR").stages
            rows["report"].append(stages["report"]["seconds"])
            rows["analysis"].append(sum(e["seconds"] for name, e in stages.items() if name != "report"))
            rows["notebook"].append(_timed_command(
                [sys.executable, str(here / "notebook_baseline.py"), str(run_dir), str(root / "notebook")],
                env, rows["notebook_cpu"]))
            rows["floor"].append(_timed(lambda: [pacsv.read_csv(f) for f in files]))
            doc = run_document(out / "HOUR")
            rows["pdf"].append(_timed(lambda: render_pdf(doc)))
        status = json.loads((out / "HOUR" / "results.json").read_text())["status"]
    med = {k: statistics.median(v) for k, v in rows.items()}
    print(f"\nside by side, {repeats} rounds (run status {status}):\n")
    print("| measured | median (s) | spread (s) | against | ratio |")
    print("|---|---:|---|---|---:|")
    print(f"| `fieldtest run`, HTML and PDF reports, whole process | {_spread(rows['fieldtest'])} | the notebook "
          f"| {med['fieldtest'] / med['notebook']:.2f}× |")
    print(f"| the notebook (`bench/notebook_baseline.py`), whole process | {_spread(rows['notebook'])} | | |")
    print(f"| CPU time (user and system) of `fieldtest run` | {_spread(rows['fieldtest_cpu'])} | the notebook's "
          f"| {med['fieldtest_cpu'] / med['notebook_cpu']:.2f}× |")
    print(f"| CPU time of the notebook | {_spread(rows['notebook_cpu'])} | | |")
    print(f"| cores `fieldtest run` keeps busy, on average (CPU time / wall time) | "
          f"{med['fieldtest_cpu'] / med['fieldtest']:.2f} | | | |")
    print(f"| the stages without the report | {_spread(rows['analysis'])} | the CSV-parse floor "
          f"| {med['analysis'] / med['floor']:.1f}× |")
    print(f"| CSV-parse floor (pyarrow, both logs) | {_spread(rows['floor'])} | | |")
    print(f"| report stage (figures, HTML, PDF) | {_spread(rows['report'])} | | |")
    print(f"| the run's PDF alone (Typst) | {_spread(rows['pdf'])} | | |")


if __name__ == "__main__":
    main()
