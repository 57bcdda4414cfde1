"""Lock records (like ``dvc.lock``): what each stage last ran with, so unchanged work is skipped.

``OUT/<run_id>/fieldtest.lock.json`` holds, per stage: its version, the values of the
parameters it reads, the fingerprints of its inputs (raw files for ingest; for every later
stage, the outputs of the stages before it), the fingerprints of its outputs, and timing.
A stage whose record matches what it would run with now, and whose outputs are still
there unchanged, is skipped. The record is written only after a stage's outputs, so a stage
that was interrupted counts as not done. Source code is not hashed: bump a stage's version.

Fingerprints are sha256 digests. A file whose size and modification time match its last
fingerprint is not read again (as DVC does), so a re-run with nothing changed reads no data.
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

from fieldtest.io.digest import hash_soon, sha256_file, sha256_now
from fieldtest.io.store import write_json

LOCK_FILE = "fieldtest.lock.json"
SCHEMA = "fieldtest.lock/1"


def _unchanged(st, previous: dict | None) -> bool:
    return bool(previous) and previous.get("size") == st.st_size and previous.get("mtime_ns") == st.st_mtime_ns


def fingerprint(path: Path, previous: dict | None = None) -> dict:
    """``{"sha256", "size", "mtime_ns"}`` of a file, reusing ``previous`` when size and mtime match."""
    st = path.stat()
    if _unchanged(st, previous):
        return previous
    return {"sha256": sha256_file(path), "size": st.st_size, "mtime_ns": st.st_mtime_ns}


def prefetch(path: Path, previous: dict | None = None) -> None:
    """Start reading the digest :func:`fingerprint` will need, in the background (none if it needs none)."""
    if not _unchanged(path.stat(), previous):
        hash_soon(path)


def verify(root: Path) -> list[tuple[str, str]]:
    """Re-hash every artefact a run's lock record lists; ``(artefact, problem)`` for each that differs.

    The size+mtime shortcut of :func:`fingerprint` misses a file changed with both kept; this
    reads every byte again.
    """
    problems = []
    for stage, entry in sorted(RunLock(root).stages.items()):
        for name, want in sorted(entry.get("outputs", {}).items()):
            path = root / name
            if not path.is_file():
                problems.append((name, f"missing (written by {stage})"))
            elif sha256_now(path) != want["sha256"]:
                problems.append((name, f"differs from what {stage} wrote (sha256)"))
    return problems


def digests(prints: dict[str, dict]) -> dict[str, str]:
    """Just the sha256 of each fingerprint: what a decision compares."""
    return {k: v["sha256"] for k, v in prints.items()}


class RunLock:
    """One run's lock record."""

    def __init__(self, root: Path) -> None:
        self.path = root / LOCK_FILE
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            self.stages: dict[str, dict] = data.get("stages", {}) if data.get("schema") == SCHEMA else {}
        except (OSError, json.JSONDecodeError):
            self.stages = {}
        self.dirty = False

    def entry(self, stage: str) -> dict | None:
        return self.stages.get(stage)

    def record(self, stage: str, *, version: int, params: dict, inputs: dict[str, str], input_prints: dict,
               outputs: dict, seconds: float) -> None:
        self.stages[stage] = {"version": version, "params": params, "inputs": inputs, "input_prints": input_prints,
                              "outputs": outputs, "seconds": round(seconds, 4),
                              "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds")}
        self.dirty = True

    def rewrote(self, stage: str, paths: list[Path]) -> None:
        """``stage``'s outputs ``paths`` were written again from the inputs its record holds
        (``fieldtest report``): their new fingerprints replace the old, so neither a re-run nor
        ``fieldtest verify`` takes them for files changed by hand. A stage without a record
        (a failed run's report) stays without one."""
        entry = self.stages.get(stage)
        if entry is None:
            return
        root = self.path.parent
        for path in paths:
            entry["outputs"][str(path.relative_to(root))] = fingerprint(path)
        self.dirty = True

    def forget(self, stage: str) -> None:
        if self.stages.pop(stage, None) is not None:
            self.dirty = True

    def save(self) -> None:
        if self.dirty:
            write_json(self.path, {"schema": SCHEMA, "stages": self.stages})
            self.dirty = False


def _changed(old: dict, new: dict, prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "(absent)"), new.get(key, "(absent)")
        if isinstance(a, dict) and isinstance(b, dict):
            out += _changed(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key} {a!r} → {b!r}")
    return out


def why_run(entry: dict | None, *, version: int, params: dict, inputs: dict[str, str],
            outputs: dict[str, dict] | None) -> str | None:
    """The reason a stage must run, or ``None`` when its record still holds.

    ``outputs`` are the current fingerprints of the outputs the record lists (``None`` when
    one of them is missing).
    """
    if entry is None:
        return "never run"
    if entry["version"] != version:
        return f"stage version {entry['version']} → {version}"
    if entry["params"] != params:
        return "parameters changed: " + "; ".join(_changed(entry["params"], params))
    old_inputs = entry["inputs"]
    if old_inputs != inputs:
        changed = sorted(k for k in set(old_inputs) | set(inputs) if old_inputs.get(k) != inputs.get(k))
        return "inputs changed: " + ", ".join(changed)
    if outputs is None:
        return "an output is missing"
    if digests(outputs) != digests(entry["outputs"]):
        return "an output was changed by hand"
    return None
