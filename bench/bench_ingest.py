"""Ingest time of a one-hour run in every format, beside the same ingest by an earlier commit.

Run with ``make bench`` (it passes ``--baseline``). One simulated hour (936,000 samples per
channel) is written as CSV, Parquet, TDMS, MDF4 and as a catman-style text export (tab
delimited, two metadata lines, a units row, no units in run.toml). Each ingest runs in a
fresh child process that times ``process_run(..., stages=("ingest",))`` alone, not the
imports; this commit and the baseline alternate, REPEATS times each, and the table gives
medians. The baseline reads the catman export's plain-CSV twin when it predates
``units_row``. The machine is shared and noisy: read the ratios.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _baseline import baseline_src  # noqa: E402
from _timing import command_env  # noqa: E402

TIME_INGEST = """
import sys, time
from pathlib import Path
from fieldtest.runner.run import process_run
run, out = Path(sys.argv[1]), Path(sys.argv[2])
t = time.perf_counter()
outcome = process_run(run, out, stages=("ingest",), force=True)
elapsed = time.perf_counter() - t
assert outcome.ok, outcome.errors
print(elapsed)
"""


def _catman(csv_run: Path, target: Path) -> Path:
    """The CSV run as a catman-style export: tab delimited, metadata lines, a units row."""
    import tomllib

    import polars as pl
    import tomli_w

    target.mkdir(parents=True)
    doc = tomllib.loads((csv_run / "run.toml").read_text())
    for name, spec in doc["sources"].items():
        frame = pl.read_csv(csv_run / spec["file"])
        units = {spec["time"]: "s", **{c["column"]: c["unit"] for c in spec["channels"].values()}}
        with (target / f"{name}.txt").open("w", encoding="utf-8") as fh:
            fh.write(f"catman Export\nDatei: {name}.BIN\n")
            fh.write("\t".join(frame.columns) + "\n" + "\t".join(units.get(c, "") for c in frame.columns) + "\n")
            frame.write_csv(fh, separator="\t", include_header=False, float_precision=9)
        spec.update(file=f"{name}.txt", delimiter="\t", skip_rows=2, units_row=True)
        for channel in spec["channels"].values():
            del channel["unit"]
    (target / "run.toml").write_text(tomli_w.dumps(doc))
    return target


def _time(run: Path, out: Path, src: Path | None) -> float:
    env = command_env(src)
    done = subprocess.run([sys.executable, "-c", TIME_INGEST, str(run), str(out)], env=env, check=True,
                          capture_output=True, text=True)
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline", help="an earlier commit to time beside this one")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        scn = Scenario(run_id="HOUR", case="field", duration_s=args.duration_s, seed=1, deflections=True,
                       artefacts={"pulse": True, "gaps": 40, "spikes": 40})
        runs = {fmt: simulate_to(scn, root / fmt, fmt=fmt) for fmt in ("csv", "parquet", "tdms", "mdf4")}
        runs["catman"] = _catman(runs["csv"], root / "catman" / "HOUR")
        baseline = baseline_src(args.baseline, root) if args.baseline else None
        old_has_units_row = baseline is not None and "units_row" in (baseline / "fieldtest/io/runconfig.py").read_text()
        rows = []
        for fmt, run in runs.items():
            new, old = [], []
            for i in range(args.repeats):
                new.append(_time(run, root / "out" / f"new-{fmt}-{i}", None))
                if baseline is not None:
                    twin = run if fmt != "catman" or old_has_units_row else runs["csv"]
                    old.append(_time(twin, root / "out" / f"old-{fmt}-{i}", baseline))
            mb = sum(p.stat().st_size for p in run.iterdir() if p.name != "run.toml") / 1e6
            rows.append((fmt, mb, statistics.median(new), statistics.median(old) if old else None,
                         min(new), max(new)))

    print(f"ingest of a {args.duration_s:g} s run (both sources), median of {args.repeats}"
          + (f"; baseline {args.baseline}" if args.baseline else "") + "\n")
    print("| format | MB | this commit (s) | spread (s) | baseline (s) | this / baseline |")
    print("|---|---:|---:|---|---:|---:|")
    for fmt, mb, new, old, lo, hi in rows:
        base = f"{old:.2f} | {new / old:.2f}" if old else " | "
        print(f"| {fmt} | {mb:.0f} | {new:.2f} | {lo:.2f}–{hi:.2f} | {base} |")
    if not old_has_units_row and args.baseline:
        print("\nThe baseline predates units_row: its catman figure is its plain-CSV ingest of the same data.")


if __name__ == "__main__":
    main()
