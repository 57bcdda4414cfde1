"""The campaign step after the runs: campaign.json, coefficients.json and the campaign report.

It has a lock record of its own (``OUT/fieldtest.lock.json``): when no run's results.json
changed and the report parameters are the same, nothing is rewritten.
"""

from __future__ import annotations

from pathlib import Path

from fieldtest.report.build import build_campaign_report
from fieldtest.runner.blas import one_blas_thread
from fieldtest.runner.lock import RunLock, fingerprint, why_run
from fieldtest.stages.campaign import CAMPAIGN_FILE, COEFFICIENTS_FILE, aggregate
from fieldtest.stages.params import Params

VERSION = 1
OUTPUTS = (CAMPAIGN_FILE, COEFFICIENTS_FILE, "campaign.html", "campaign.pdf")


def load_libraries() -> None:
    """Import what the campaign step uses beyond a run's stages (the pooling's statsmodels), for a
    process that is about to take the step."""
    from fieldtest.core.pooling import load_libraries as pooling_libraries

    pooling_libraries()


def finish_campaign(out: Path, run_ids: list[str], *, params: Params, force: bool = False) -> bool:
    """Aggregate and report, unless nothing changed. Returns whether it ran."""
    lock = RunLock(out)
    entry = lock.entry("campaign")
    inputs = {f"{r}/results.json": fingerprint(out / r / "results.json")["sha256"]
              for r in run_ids if (out / r / "results.json").is_file()}
    settings = {"pdf": params.report.pdf, "runs": sorted(run_ids)}
    current = None
    if entry:
        current = {}
        for name, old in entry["outputs"].items():
            if not (out / name).is_file():
                current = None
                break
            current[name] = fingerprint(out / name, old)
    if not force and why_run(entry, version=VERSION, params=settings, inputs=inputs, outputs=current) is None:
        return False
    with one_blas_thread():
        aggregate(out, run_ids)
        build_campaign_report(out, pdf=params.report.pdf)
    outputs = {name: fingerprint(out / name) for name in OUTPUTS if (out / name).is_file()}
    lock.record("campaign", version=VERSION, params=settings, inputs=inputs, input_prints={}, outputs=outputs,
                seconds=0.0)
    lock.save()
    return True

