"""``fieldtest verify``: re-hash every stored artefact against its lock record."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from fieldtest.cli.common import CONTEXT_SETTINGS, handle_errors, json_option, verbose_option
from fieldtest.cli.main import cli


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("out", type=click.Path(exists=True, file_okay=False, path_type=Path))
@json_option
@verbose_option
@handle_errors
def verify(out: Path, as_json: bool, verbose: bool) -> None:
    """Re-hash every artefact under OUT and name those that differ from their lock record.

    A re-run skips a file whose size and modification time are unchanged (as DVC does), so a
    file corrupted with both kept goes unnoticed until this check reads every byte. Exit
    status: 0 when everything matches, 1 when anything differs or is missing; `fieldtest run
    RAW --out OUT --force` (or `--from STAGE`) then rewrites it.

    \b
    Example:
      fieldtest verify reports/sample
    """
    from fieldtest.runner.lock import LOCK_FILE, verify as verify_run

    runs = sorted(p.parent for p in out.glob(f"*/{LOCK_FILE}"))
    found = {r.name: verify_run(r) for r in runs}
    bad = {k: v for k, v in found.items() if v}
    if as_json:
        click.echo(json.dumps({"runs": len(runs), "differ": {k: [{"artefact": a, "problem": p} for a, p in v]
                                                             for k, v in bad.items()}}, indent=2))
    else:
        for run_id, problems in bad.items():
            for artefact, problem in problems:
                click.echo(f"{run_id}: {artefact}: {problem}")
        n = sum(len(v) for v in bad.values())
        click.echo(f"{len(runs)} run(s) checked: " + (f"{n} artefact(s) differ in {len(bad)} run(s); "
                                                     "`fieldtest run RAW --out OUT --force` rewrites them"
                                                     if bad else "every artefact matches its lock record"))
    sys.exit(1 if bad else 0)
