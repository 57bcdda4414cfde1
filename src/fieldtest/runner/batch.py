"""Scheduled batch reprocessing: a batch file of campaigns, each under its output folder's lock (non-blocking).

Batch file (TOML); paths are relative to the batch file's folder::

    summary = "reports/batch-summary.json"   # optional: one summary of the whole batch
    [[campaigns]]
    raw = "data/raw/sample"
    out = "reports/sample"
    jobs = 2                                 # optional
    config = "configs/campaigns/sample.toml" # optional; default the campaign folder's fieldtest.toml
    set = ["filter.cutoff_hz=2.0"]           # optional overrides

Exit codes, for a scheduler to act on: 0 every run ok; 1 a run failed (see the summary);
2 usage error (a bad batch file); 75 (EX_TEMPFAIL) no run failed but a campaign was locked
by another batch and was skipped; try again later.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import time
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from fieldtest.errors import BusyError, ConfigError, FieldtestError
from fieldtest.io.runconfig import read_toml
from fieldtest.io.store import write_json
from fieldtest.io.validation import validated
from fieldtest.runner.campaign_runs import check_out_dir, process_campaign
from fieldtest.runner.log import CampaignLog, outcome_line
from fieldtest.runner.outlock import out_lock
from fieldtest.runner.params import campaign_config_for, load_params
from fieldtest.runner.run import RunOutcome

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_BUSY = 0, 1, 2, 75


class CampaignEntry(BaseModel):
    model_config = ConfigDict(extra="forbid", populate_by_name=True)
    raw: Path
    out: Path
    jobs: int = Field(1, ge=1)
    config: Path | None = None
    overrides: list[str] = Field(default_factory=list, alias="set")


class BatchFile(BaseModel):
    model_config = ConfigDict(extra="forbid")
    summary: Path | None = None
    campaigns: list[CampaignEntry] = Field(min_length=1)


def load_batch(path: Path) -> BatchFile:
    """Parse a batch file; relative paths are taken from its folder."""
    data = read_toml(path)
    batch = validated(BatchFile, data, file=str(path))
    base = path.resolve().parent
    fix = lambda p: p if p is None else (p if p.is_absolute() else base / p).resolve()  # noqa: E731
    return BatchFile(summary=fix(batch.summary), campaigns=[
        c.model_copy(update={"raw": fix(c.raw), "out": fix(c.out), "config": fix(c.config)}) for c in batch.campaigns])


def _run_line(outcome: RunOutcome) -> dict:
    return {"run_id": outcome.run_id, "status": outcome.status, "ran": outcome.ran, "skipped": outcome.skipped,
            "seconds": round(outcome.seconds, 3), "error": outcome.errors[0]["message"] if outcome.errors else None}


def run_batch(path: Path, *, echo=print) -> tuple[int, dict]:
    """Process every campaign of the batch file that is not locked by another batch.

    Returns the exit code and the summary (also written to each campaign's
    ``OUT/batch-summary.json`` and to the batch's ``summary`` file).
    """
    batch = load_batch(path)
    started = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    reports, busy, failed = [], False, False
    for entry in batch.campaigns:
        t0 = time.perf_counter()
        report = {"raw": str(entry.raw), "out": str(entry.out), "status": "ok", "runs": []}
        try:
            check_out_dir(entry.raw, entry.out)  # before the lock file or the log is written
        except ConfigError as exc:
            report.update(status="error", error=str(exc))
            failed = True
            echo(f"{entry.out}: error: {exc}")
            reports.append(report)
            continue
        held = contextlib.ExitStack()
        try:
            held.enter_context(out_lock(entry.out))  # one writer per output folder, batch or not
        except BusyError as exc:
            report["status"] = "busy"
            busy = True
            echo(f"{entry.out}: busy ({exc.message}); skipped")
            reports.append(report)
            continue
        except OSError as exc:  # an output folder that cannot be made or written: one line, the batch goes on
            report.update(status="error", error=f"{entry.out}: cannot be written ({exc.strerror or exc})")
            failed = True
            echo(f"{entry.out}: error: cannot be written ({exc.strerror or exc})")
            reports.append(report)
            continue
        log = CampaignLog(entry.out)
        log.write(f"batch {path}: start")

        def done(o: RunOutcome, out=entry.out, log=log) -> None:
            log.write(outcome_line(o))
            echo(f"{out.name}/{outcome_line(o).removeprefix('run ')}")

        try:
            params, _ = load_params(config=entry.config or campaign_config_for(entry.raw),
                                    overrides=tuple(entry.overrides))
            outcomes = process_campaign(entry.raw, entry.out, params=params, jobs=entry.jobs, on_done=done)
            report["runs"] = [_run_line(o) for o in outcomes]
            if not all(o.ok for o in outcomes):
                report["status"] = "failed"
                failed = True
        except FieldtestError as exc:
            report["status"] = "error"
            report["error"] = str(exc)
            failed = True
            echo(f"{entry.out}: error: {exc}")
        finally:
            report["seconds"] = round(time.perf_counter() - t0, 3)
            log.write(f"batch {path}: {report['status']} in {report['seconds']:.1f} s")
            log.close()
            write_json(entry.out / "batch-summary.json", {"batch": str(path), "started": started, **report})
            held.close()
        reports.append(report)
    code = EXIT_FAILED if failed else EXIT_BUSY if busy else EXIT_OK
    summary = {"schema": "fieldtest.batch/1", "batch": str(path), "started": started,
               "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "exit_code": code,
               "campaigns": reports}
    if batch.summary is not None:
        write_json(batch.summary, summary)
    return code, summary
