"""Report: the run's HTML and PDF, from its stored stage outputs."""

from __future__ import annotations

from pydantic import BaseModel

from fieldtest.report.build import build_run_report
from fieldtest.stages.base import RunContext, Stage, StageOutput

NAME, VERSION = "report", 1


def run(ctx: RunContext, params: BaseModel) -> StageOutput:
    # results.json is written after the stages; the report reads the freshest one, so the
    # runner writes results.json before this stage and again after it (see runner.run).
    written = build_run_report(ctx.store.root, pdf=params.pdf)
    return StageOutput(results={"quality": {"report_files": [p.name for p in written]}})


STAGE = Stage(
    name=NAME,
    version=VERSION,
    reads=("results.json", "*/summary.json", "sync/aligned.parquet", "filter/filtered.parquet",
           "spectrum/amplitude.parquet", "fit/predicted.parquet"),
    writes=("report.html", "report.pdf"),
    func=run,
    description="self-contained HTML report and a PDF of the same content",
    always=True,
)
