"""``fieldtest batch``: unattended reprocessing of campaigns, for cron or a systemd timer."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from fieldtest.cli.common import CONTEXT_SETTINGS, handle_errors, json_option, verbose_option
from fieldtest.cli.main import cli


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("batch_file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@json_option
@verbose_option
@handle_errors
def batch(batch_file: Path, as_json: bool, verbose: bool) -> None:
    """Reprocess every campaign listed in BATCH_FILE, only what changed.

    Each campaign is processed under a non-blocking lock (OUT/.fieldtest-batch.lock): a
    campaign that another batch is working on is skipped, not waited for. One log line per
    run goes to standard output; a summary goes to OUT/batch-summary.json (and to the file
    the batch file's `summary` names).

    \b
    Exit status: 0 every run ok; 1 a run failed; 2 usage error (bad batch file);
    75 no run failed but a campaign was busy and was skipped (try again later).

    \b
    Example:
      fieldtest batch pipeline/batch.toml
    """
    from fieldtest.errors import ConfigError
    from fieldtest.runner.batch import EXIT_USAGE, run_batch

    try:
        code, summary = run_batch(batch_file, echo=(lambda line: None) if as_json else click.echo)
    except ConfigError as exc:
        click.echo(f"Error: {exc}", err=True)
        sys.exit(EXIT_USAGE)
    if as_json:
        click.echo(json.dumps(summary, indent=2))
    sys.exit(code)
