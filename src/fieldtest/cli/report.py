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
    """Rebuild every run's report and the campaign report in OUT, without recomputing.

    Reads results.json and the stage outputs under OUT/<run_id>/ and writes report.html
    (and report.pdf) beside them, then campaign.html (and campaign.pdf) when OUT holds a
    campaign.json. The same stage outputs give the same reports; only the generation
    timestamp differs.

    \b
    Example:
      fieldtest report reports/sample
    """
    from fieldtest.report.build import build_campaign_report, build_run_report
    from fieldtest.runner.outlock import out_lock

    runs = sorted(p.parent for p in out.glob("*/results.json"))
    if not runs and not (out / "campaign.json").is_file():
        raise click.UsageError(f"{out} holds no run results (no */results.json); run `fieldtest run` first")
    with out_lock(out, wait=wait):
        for root in runs:
            for path in build_run_report(root, pdf=pdf):
                click.echo(str(path))
        if (out / "campaign.json").is_file():
            for path in build_campaign_report(out, pdf=pdf):
                click.echo(str(path))
