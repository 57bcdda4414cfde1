"""Every number in results.json, campaign.json and coefficients.json equal to an earlier commit's.

Runs the bundled sample campaign and a simulated one-hour run with this commit's code and
with the ``--baseline`` commit's (unpacked with git archive, in a fresh process each), without
the PDF, and compares every numeric value of every JSON file they write, to ``--rtol``
(default 1e-9) relative. Strings, booleans and the structure must match exactly; the
provenance (library versions, timestamps) is left out. Exit 1 on any difference.

    python bench/same_numbers.py --baseline 5c78a4c
    python bench/same_numbers.py --baseline 3eafece --set pipeline.memory_mb=256   # blocks against whole

``--set`` applies to this commit's runs only: with a small ``pipeline.memory_mb`` they are
processed in blocks of a few tens of seconds, and compared with a commit that held every
run whole.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _baseline import baseline_src  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
VOLATILE = ("provenance", "generated")  # library versions and times: how, not what


def _run(raw: Path, out: Path, src: Path, config: Path | None, extra: tuple[str, ...] = ()) -> None:
    cmd = [sys.executable, "-m", "fieldtest", "run", str(raw), "--out", str(out), "--set", "report.pdf=false"]
    for item in extra:
        cmd += ["--set", item]
    if config is not None:
        cmd += ["--config", str(config)]
    subprocess.run(cmd, env={**os.environ, "PYTHONPATH": str(src)}, check=True, capture_output=True)


def _compare(a, b, path: str, rtol: float, worst: list) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{path}: keys differ: {sorted(set(a) ^ set(b))}"]
        return [d for k in a if k not in VOLATILE for d in _compare(a[k], b[k], f"{path}/{k}", rtol, worst)]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items against {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _compare(x, y, f"{path}[{i}]", rtol, worst)]
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        rel = 0.0 if a == b else abs(a - b) / max(abs(a), abs(b))
        worst.append((rel, path))
        return [] if rel <= rtol or (math.isnan(a) and math.isnan(b)) else [f"{path}: {a!r} against {b!r} ({rel:.2e})"]
    return [] if a == b else [f"{path}: {a!r} against {b!r}"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, help="the earlier commit")
    parser.add_argument("--duration-s", type=float, default=3600.0, help="length of the simulated run")
    parser.add_argument("--rtol", type=float, default=1e-9)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="a parameter for this commit's runs only, e.g. pipeline.memory_mb=256 "
                             "(small blocks)")
    args = parser.parse_args()
    from fieldtest.runner.simulate import simulate_to
    from fieldtest.sim.scenario import Scenario

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        old_src = baseline_src(args.baseline, root)
        scn = Scenario(run_id="HOUR", case="field", duration_s=args.duration_s, seed=1, deflections=True,
                       artefacts={"pulse": True, "gaps": 40, "spikes": 40})
        simulate_to(scn, root / "hour", fmt="csv")
        campaigns = {"sample": (REPO / "data" / "raw" / "sample", REPO / "configs" / "campaigns" / "sample.toml"),
                     f"{args.duration_s:g} s run": (root / "hour", None)}
        failures, worst, files = [], [], 0
        for name, (raw, config) in campaigns.items():
            new, old = root / "new" / name, root / "old" / name
            _run(raw, new, REPO / "src", config, tuple(args.overrides))
            _run(raw, old, old_src, config)
            for path in sorted(new.rglob("*.json")):
                rel = path.relative_to(new)
                if rel.name in ("fieldtest.lock.json", "summary.json") or rel.name.startswith("."):
                    continue  # records of how the files were made; results.json carries every result
                if not (old / rel).is_file():
                    print(f"new in this commit: {name}/{rel}")
                    continue
                files += 1
                failures += _compare(json.loads(path.read_text()), json.loads((old / rel).read_text()),
                                     f"{name}/{rel}", args.rtol, worst)
    worst.sort(reverse=True)
    print(f"{files} JSON files, {len(worst)} numbers compared with {args.baseline}; largest relative difference "
          f"{worst[0][0]:.2e} at {worst[0][1]}" if worst else "nothing compared")
    for line in failures[:40]:
        print("DIFFERS", line)
    print("identical to rtol" if not failures else f"{len(failures)} difference(s)", f"{args.rtol:g}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
