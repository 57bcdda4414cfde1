"""``fieldtest schema`` and ``fieldtest init``: the files fieldtest reads, described and drafted."""

from __future__ import annotations

import json
from pathlib import Path

import click

from fieldtest.cli.common import CONTEXT_SETTINGS, handle_errors, verbose_option
from fieldtest.cli.main import cli

_NAMES = ("run-toml", "vehicle", "results", "coefficients")


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("name", type=click.Choice(_NAMES))
@handle_errors
def schema(name: str) -> None:
    """Print the JSON Schema of NAME: run.toml, a vehicle file, results.json or coefficients.json.

    Generated from the models fieldtest validates with; docs/schemas/ holds the same files,
    for editors that validate TOML and JSON (Even Better TOML, VS Code, taplo).

    \b
    Examples:
      fieldtest schema run-toml > run-toml.schema.json
      fieldtest schema results
    """
    from fieldtest.io.schemas import json_schema

    click.echo(json.dumps(json_schema(name), indent=2, ensure_ascii=False))


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--force", is_flag=True, help="Overwrite an existing run.toml.")
@click.option("--stdout", "to_stdout", is_flag=True, help="Print the draft instead of writing RUN_DIR/run.toml.")
@verbose_option
@handle_errors
def init(run_dir: Path, force: bool, to_stdout: bool, verbose: bool) -> None:
    """Draft a run.toml for the raw files in RUN_DIR.

    Sniffs each file (CSV and text exports, Parquet, TDMS, MDF4): delimiter, decimal mark,
    encoding, metadata lines, a units row, the time column and its unit or format, the rate,
    the channel groups. Maps columns to canonical signals by name and unit, and marks each
    guess it is unsure of with '# CHECK'. Writes RUN_DIR/run.toml (never over an existing one
    without --force), and lists what is left to fill in.

    \b
    Examples:
      fieldtest init data/raw/campaign/R07 --stdout
      fieldtest init data/raw/campaign/R07 && fieldtest run data/raw/campaign/R07 --out out
    """
    from fieldtest.io.draft import draft_run
    from fieldtest.io.runconfig import RUN_FILE
    from fieldtest.io.store import write_bytes

    target = run_dir / RUN_FILE
    if target.exists() and not force and not to_stdout:
        raise click.UsageError(f"{target} exists; --force overwrites it, --stdout prints the draft instead")
    text, todo = draft_run(run_dir)
    if to_stdout:
        click.echo(text, nl=False)
    else:
        write_bytes(target, text.encode("utf-8"))
        click.echo(f"wrote {target}")
    for item in todo:
        click.echo(f"check: {item}", err=to_stdout)
