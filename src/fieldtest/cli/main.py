"""``fieldtest``: the command group and the pipeline commands (run and each stage)."""

from __future__ import annotations

from pathlib import Path

import click

from fieldtest import __version__
from fieldtest.cli.common import (
    CONTEXT_SETTINGS,
    echo_outcomes,
    handle_errors,
    json_option,
    out_option,
    raw_argument,
    verbose_option,
)


@click.group(context_settings=CONTEXT_SETTINGS)
@click.version_option(__version__, "--version", prog_name="fieldtest")
def cli() -> None:
    """Crosswind field tests of rail vehicles: calibrate D ≈ C·θ + E·y + j, report, monitor.

    \b
    Example:
      fieldtest run data/raw/sample --out reports/sample
    """


def _run_stages(raw: Path, out: Path, stages: tuple[str, ...] | None, as_json: bool, verbose: bool) -> None:
    from fieldtest.runner.run import process_campaign

    try:
        outcomes = process_campaign(raw, out, stages=stages)
    except Exception as exc:
        from fieldtest.errors import ConfigError

        if isinstance(exc, ConfigError):
            raise click.UsageError(str(exc)) from exc
        raise
    echo_outcomes(outcomes, as_json=as_json, verbose=verbose, out=out)


@cli.command(context_settings=CONTEXT_SETTINGS)
@raw_argument
@out_option
@json_option
@verbose_option
@handle_errors
def run(raw: Path, out: Path, as_json: bool, verbose: bool) -> None:
    """Run every stage for every run folder under RAW.

    RAW is a campaign folder (every folder below it that holds a run.toml is a run) or a
    single run folder. Each run writes OUT/<run_id>/results.json. Exit status: 0 when every
    run succeeded, 1 when any failed, 2 on a usage error.

    \b
    Example:
      fieldtest run data/raw/sample --out reports/sample
    """
    _run_stages(raw, out, None, as_json, verbose)


def _stage_command(name: str, summary: str) -> None:
    @cli.command(name=name, context_settings=CONTEXT_SETTINGS, help=(
        f"{summary}\n\nRuns the {name} stage alone for every run folder under RAW, reading the "
        f"artefacts earlier stages left in OUT.\n\n\b\nExample:\n  fieldtest {name} data/raw/sample --out reports/sample"
    ))
    @raw_argument
    @out_option
    @json_option
    @verbose_option
    @handle_errors
    def command(raw: Path, out: Path, as_json: bool, verbose: bool) -> None:
        _run_stages(raw, out, (name,), as_json, verbose)


_stage_command("ingest", "Read raw sources, check their time bases, convert units and write Parquet.")
_stage_command("sync", "Align the posture clock to the wheelset clock, despike, resample to one grid, compute indices.")
_stage_command("filter", "Zero-phase low-pass: 2 Hz for D, indices and posture, 1 Hz for accelerations.")
_stage_command("spectrum", "Amplitude spectra, Welch PSDs and dominant frequencies.")
_stage_command("fit", "Fit D3, D2 and D1 with HAC intervals; peaks, CerrD, exceedances, analytic coefficients.")


def main() -> None:
    """Console-script entry point."""
    cli(prog_name="fieldtest")


# Command groups in their own modules register themselves on import.
from fieldtest.cli import model as _model  # noqa: E402,F401
from fieldtest.cli import report as _report  # noqa: E402,F401
from fieldtest.cli import sim as _sim  # noqa: E402,F401
