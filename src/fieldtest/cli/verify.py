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
    """Re-hash every artefact under OUT (each run's, and the campaign's: coefficients.json and the
    campaign report), or of one run (OUT/RUN_ID), and name those that differ from their lock record.

    A re-run skips a file whose size and modification time are unchanged (as DVC does), so a
    file corrupted with both kept goes unnoticed until this check reads every byte. Exit
    status: 0 when everything matches, 1 when anything differs or is missing, 2 when OUT holds
    no lock record; `fieldtest run RAW --out OUT --force` (or `--from STAGE`) then rewrites it.

    \b
    Example:
      fieldtest verify reports/sample
    """
    from fieldtest.runner.lock import LOCK_FILE, verify as verify_run

    # the runs' lock records, and OUT's own: the campaign step's (coefficients.json, the campaign
    # report), or, when OUT is one run's folder, that run's
    runs = {p.parent.name: p.parent for p in sorted(out.glob(f"*/{LOCK_FILE}"))}
    own = (out / LOCK_FILE).is_file()
    campaign = verify_run(out) if own and runs else None
    if own and not runs:
        runs = {out.name: out}
    if not runs:  # the wrong folder must never pass as verified
        raise click.UsageError(f"{out} holds no lock record ({LOCK_FILE}, its own or in a folder in it), so "
                               "there is nothing to verify; give the OUT of `fieldtest run`, or one run's folder in it")
    bad = {k: v for k, v in ((name, verify_run(root)) for name, root in runs.items()) if v}
    if as_json:
        click.echo(json.dumps({"runs": len(runs), "campaign": campaign is not None,
                               "differ": {k: [{"artefact": a, "problem": p} for a, p in v] for k, v in bad.items()},
                               "campaign_differs": [{"artefact": a, "problem": p} for a, p in campaign or []]},
                              indent=2))
    else:
        lines = [(name, a, p) for name, v in bad.items() for a, p in v]
        lines += [("campaign", a, p) for a, p in campaign or []]
        for name, artefact, problem in lines:
            click.echo(f"{name}: {artefact}: {problem}")
        where = [*bad, *(["the campaign"] if campaign else [])]
        click.echo(f"{len(runs)} run(s){'' if campaign is None else ' and the campaign'} checked: "
                   + (f"{len(lines)} artefact(s) differ in {', '.join(where)}; `fieldtest run RAW --out OUT --force` "
                      "rewrites them" if lines else "every artefact matches its lock record"))
    sys.exit(1 if bad or campaign else 0)
