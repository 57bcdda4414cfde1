"""``fieldtest report``: rebuild reports from stored stage outputs."""

from __future__ import annotations

from pathlib import Path

import click

from fieldtest.cli.common import CONTEXT_SETTINGS, handle_errors, verbose_option, wait_option
from fieldtest.cli.main import cli


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--pdf/--no-pdf", default=True, show_default=True, help="Also write the PDFs.")
@wait_option
@verbose_option
@handle_errors
def report(out: Path, pdf: bool, wait: bool, verbose: bool) -> None:
    """Rebuild every run's report and the campaign report in OUT (or one run's report:
    OUT/RUN_ID), without recomputing.

    Reads results.json and the stage outputs under OUT/<run_id>/ and writes report.html
    (and report.pdf) beside them, then campaign.html (and campaign.pdf) when OUT holds a
    campaign.json. The same stage outputs give the same reports; only the generation
    timestamp differs. The lock records take the new reports' fingerprints, so `fieldtest
    verify` and the next `fieldtest run` accept them.

    \b
    Example:
      fieldtest report reports/sample
      fieldtest report reports/sample/R01 --no-pdf
    """
    from fieldtest.report.build import build_campaign_report, build_run_report
    from fieldtest.runner.lock import RunLock
    from fieldtest.runner.outlock import out_lock

    one_run = (out / "results.json").is_file()  # OUT/RUN_ID: that run's report alone
    runs = [out] if one_run else sorted(p.parent for p in out.glob("*/results.json"))
    campaign = not one_run and (out / "campaign.json").is_file()
    predicted = [root for root in runs if "predict" in RunLock(root).stages]  # posture only: no calibration report
    runs = [root for root in runs if root not in predicted]
    if not runs and not campaign:
        if predicted:
            raise click.UsageError(f"{out} holds only `fieldtest predict` runs, which have no report; their "
                                   "predictions are in their results.json")
        raise click.UsageError(f"{out} holds no run results (no results.json in it or in a folder in it); "
                               "run `fieldtest run` first")
    for root in predicted:
        click.echo(f"{root}: skipped: a `fieldtest predict` run has no report; its prediction is in its "
                   "results.json", err=True)
    with out_lock(out.parent if one_run else out, wait=wait):  # the OUT that `fieldtest run` writes
        rebuilds = [(root, "report", build_run_report) for root in runs]
        if campaign:
            rebuilds.append((out, "campaign", build_campaign_report))
        for root, stage, build in rebuilds:
            written = build(root, pdf=pdf)
            lock = RunLock(root)
            lock.rewrote(stage, written)
            lock.save()
            for path in written:
                click.echo(str(path))
