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
    usage_errors,
    vehicles_option,
    verbose_option,
    wait_option,
)
from fieldtest.io import behind, digest


class Terminated(BaseException):
    """SIGTERM, raised where the process is, so that every ``finally`` and temporary-file cleanup runs."""


def _terminate(signum, frame):
    raise Terminated


def _kept(argv: list[str]) -> str:
    """What an interrupted command keeps, for its one line: a command that processes runs keeps
    those that finished; any other (a monitor, whose summary is written) has just stopped."""
    from fieldtest.runner.registry import STAGE_NAMES

    command = next((a for a in argv if not a.startswith("-")), "")
    if command in ("run", "predict", "batch", *STAGE_NAMES):
        return "; the runs that finished are complete, the rest run again on the next invocation"
    return ""


class FieldtestGroup(click.Group):
    """The command group. With ``--json`` anywhere on the line, usage errors come out as JSON too.

    Ctrl-C exits 130 and SIGTERM 143 (128 + the signal), each with one line; both unwind the
    stack first, so temporary files are removed and no half-written file is left. When the
    reader of the output goes away (``fieldtest status ... | head``), the command stops the same
    way, silently, with 141 (128 + SIGPIPE, what a shell reports for a command the pipe ended).
    """

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except BrokenPipeError:
            import os
            import sys

            # what is still buffered for the pipe, or written on the way out, goes nowhere
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
            sys.exit(141)

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        import signal
        import sys

        argv = list(sys.argv[1:] if args is None else args)
        if not standalone_mode:
            return super().main(argv, prog_name, complete_var, standalone_mode, **extra)
        as_json = "--json" in argv
        previous = signal.signal(signal.SIGTERM, _terminate)
        try:
            code = super().main(argv, prog_name, complete_var, standalone_mode=False, **extra)
        except click.ClickException as exc:
            if as_json:
                import json

                kind = "usage" if isinstance(exc, click.UsageError) else "error"
                click.echo(json.dumps({"error": exc.format_message(), "kind": kind, "exit_code": exc.exit_code}))
            else:
                exc.show()
            sys.exit(exc.exit_code)
        except click.Abort as exc:
            if isinstance(exc.__cause__, KeyboardInterrupt):
                click.echo(f"fieldtest: interrupted (Ctrl-C){_kept(argv)}", err=True)
                sys.exit(130)
            click.echo("Aborted!", err=True)
            sys.exit(1)
        except Terminated:
            click.echo(f"fieldtest: stopped (SIGTERM){_kept(argv)}", err=True)
            sys.exit(143)
        finally:
            signal.signal(signal.SIGTERM, previous)
            # the digests still under way are of no use once the command is done, and Python
            # would wait for them at exit (a day's raw log: tens of seconds after a Ctrl-C); nor
            # are the tables an interrupted run had yet to write
            digest.abandon()
            behind.abandon()
        sys.exit(code if isinstance(code, int) else 0)


@click.group(cls=FieldtestGroup, context_settings=CONTEXT_SETTINGS)
@click.version_option(__version__, "--version", prog_name="fieldtest")
def cli() -> None:
    """Crosswind field tests of rail vehicles: calibrate D ≈ C·θ + E·y + j, report, monitor.

    \b
    Example:
      fieldtest run data/raw/sample --out reports/sample
    """


def _params(config: Path | None, overrides: tuple[str, ...], raw: Path):
    from fieldtest.runner.params import campaign_config_for, load_params

    params, _ = load_params(config=config or campaign_config_for(raw), overrides=overrides)
    return params


def _run_stages(raw: Path, out: Path, stages: tuple[str, ...] | None, *, as_json: bool, verbose: bool,
                jobs: int = 1, scheduler: str | None = None, force: bool = False, force_from: str | None = None,
                config: Path | None = None, overrides: tuple[str, ...] = (), vehicles_dirs: tuple[Path, ...] = (),
                wait: bool = False) -> None:
    from fieldtest.cli.progress import Reporter
    from fieldtest.runner.campaign_runs import campaign_runs, check_out_dir, process_campaign
    from fieldtest.runner.outlock import out_lock
    from fieldtest.runner.registry import STAGE_NAMES

    with usage_errors():
        check_out_dir(raw, out)  # before anything is written, even the log
        params = _params(config, overrides, raw)
        n_runs = len(campaign_runs(raw))
    with out_lock(out, wait=wait):  # one writer per output folder
        reporter = Reporter(out, n_runs=n_runs, n_stages=len(stages or STAGE_NAMES), verbose=verbose, quiet=as_json)
        outcomes = []
        try:
            with usage_errors():
                outcomes = process_campaign(raw, out, stages=stages, params=params, jobs=jobs, scheduler=scheduler,
                                            force=force, force_from=force_from, vehicles_dirs=vehicles_dirs,
                                            progress=reporter.stage if jobs <= 1 and not scheduler else None,
                                            on_done=reporter.run_done, campaign=stages is None)
        finally:
            reporter.close(outcomes)
        reporter.summary_table(outcomes)
        echo_outcomes(outcomes, as_json=as_json, verbose=verbose, out=out)


def pipeline_options(func):
    """Options shared by `run` and the stage commands."""
    options = [
        click.option("--jobs", "-j", type=click.IntRange(1), default=1, show_default=True,
                     help="Process this many runs at once (a process pool)."),
        click.option("--scheduler", metavar="ADDRESS|local",
                     help="Run on a Dask cluster at ADDRESS, or start a LocalCluster with 'local' (needs fieldtest[dask])."),
        click.option("--force", is_flag=True, help="Run every stage, even those whose lock record still holds."),
        click.option("--config", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                     help="Campaign parameters (default: fieldtest.toml in the campaign folder, if it has one)."),
        click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE",
                     help="Override one parameter, e.g. --set filter.cutoff_hz=1.5 (repeatable)."),
        vehicles_option,
        wait_option,
    ]
    for option in reversed(options):
        func = option(func)
    return func


@cli.command(context_settings=CONTEXT_SETTINGS)
@raw_argument
@out_option
@pipeline_options
@click.option("--from", "force_from", metavar="STAGE", help="Re-run this stage and every stage after it.")
@json_option
@verbose_option
@handle_errors
def run(raw: Path, out: Path, jobs: int, scheduler: str | None, force: bool, config: Path | None,
        overrides: tuple[str, ...], vehicles_dirs: tuple[Path, ...], wait: bool, force_from: str | None,
        as_json: bool, verbose: bool) -> None:
    """Run every stage for every run folder under RAW, skipping work that is up to date.

    RAW is a campaign folder (every folder below it that holds a run.toml is a run) or a
    single run folder. Each run writes OUT/<run_id>/results.json and its report; the campaign
    writes OUT/campaign.json, OUT/coefficients.json and OUT/campaign.html. A stage is skipped
    when its lock record (OUT/<run_id>/fieldtest.lock.json) matches its version, parameters
    and inputs. Exit status: 0 when every run succeeded, 1 when any failed, 2 on a usage error.

    \b
    Examples:
      fieldtest run data/raw/sample --out reports/sample
      fieldtest run data/raw/sample --out reports/sample --jobs 2 --set filter.cutoff_hz=1.5
      fieldtest run data/raw/sample --out reports/sample --from fit
    """
    _run_stages(raw, out, None, as_json=as_json, verbose=verbose, jobs=jobs, scheduler=scheduler, force=force,
                force_from=force_from, config=config, overrides=overrides, vehicles_dirs=vehicles_dirs, wait=wait)


def _stage_command(name: str, summary: str) -> None:
    @cli.command(name=name, context_settings=CONTEXT_SETTINGS, help=(
        f"{summary}\n\nRuns the {name} stage alone for every run folder under RAW, reading the "
        f"artefacts earlier stages left in OUT (skipped when its lock record still holds).\n\n\b\nExample:\n"
        f"  fieldtest {name} data/raw/sample --out reports/sample"
    ))
    @raw_argument
    @out_option
    @pipeline_options
    @json_option
    @verbose_option
    @handle_errors
    def command(raw: Path, out: Path, jobs: int, scheduler: str | None, force: bool, config: Path | None,
                overrides: tuple[str, ...], vehicles_dirs: tuple[Path, ...], wait: bool, as_json: bool,
                verbose: bool) -> None:
        _run_stages(raw, out, (name,), as_json=as_json, verbose=verbose, jobs=jobs, scheduler=scheduler,
                    force=force, config=config, overrides=overrides, vehicles_dirs=vehicles_dirs, wait=wait)


_stage_command("ingest", "Read raw sources, check their time bases, convert units and write Parquet.")
_stage_command("sync", "Align the posture clock to the wheelset clock, despike, resample to one grid, compute indices.")
_stage_command("filter", "Zero-phase low-pass: 2 Hz for D, indices and posture, 1 Hz for accelerations.")
_stage_command("spectrum", "Amplitude spectra, Welch PSDs and dominant frequencies.")
_stage_command("fit", "Fit D3, D2 and D1 with intervals (HAC and the clock); peaks, CerrD, exceedances, analytic coefficients.")


@cli.command(context_settings=CONTEXT_SETTINGS)
@raw_argument
@out_option
@click.option("--config", type=click.Path(exists=True, dir_okay=False, path_type=Path), help="Campaign parameters.")
@click.option("--set", "overrides", multiple=True, metavar="SECTION.KEY=VALUE", help="Override one parameter.")
@click.option("--force", is_flag=True, help="Show what --force would run.")
@click.option("--from", "force_from", metavar="STAGE", help="Show what --from STAGE would run.")
@json_option
@verbose_option
@handle_errors
def status(raw: Path, out: Path, config: Path | None, overrides: tuple[str, ...], force: bool,
           force_from: str | None, as_json: bool, verbose: bool) -> None:
    """Show what `fieldtest run` would run for each run under RAW, and why.

    \b
    Example:
      fieldtest status data/raw/sample --out reports/sample --set filter.cutoff_hz=1.5
    """
    import json

    from fieldtest.runner.campaign_runs import campaign_runs
    from fieldtest.runner.decide import plan_run

    with usage_errors():
        params = _params(config, overrides, raw)
        runs = campaign_runs(raw)
        plans = [plan_run(r, out, params=params, force=force, force_from=force_from) for r in runs]
    if as_json:
        click.echo(json.dumps([{"run_id": rid, "stages": [{"stage": s, "runs": why is not None, "why": why}
                                                          for s, why in plan]} for rid, plan in plans], indent=2))
        return
    for run_id, plan in plans:
        todo = [(s, why) for s, why in plan if why]
        click.echo(f"{run_id}: " + ("up to date" if not todo else f"{len(todo)} stage(s) would run"))
        for s, why in plan:
            click.echo(f"  {s:<10} {'run: ' + why if why else 'skip (up to date)'}")


def main() -> None:
    """Console-script entry point: the command, then a quick exit (no teardown of the loaded
    libraries, about a second; see :mod:`fieldtest.runner.quick_exit`). The process is the
    command's own, so what the stage imports make is frozen for the garbage collector
    (:func:`fieldtest.runner.registry.freeze_after_load`)."""
    from fieldtest.runner import registry
    from fieldtest.runner.quick_exit import quick_exit

    registry.freeze_after_load()
    try:
        cli(prog_name="fieldtest")
    except SystemExit as exc:
        quick_exit(exc.code)


# Command groups in their own modules register themselves on import.
from fieldtest.cli import batch as _batch  # noqa: E402,F401
from fieldtest.cli import info as _info  # noqa: E402,F401
from fieldtest.cli import model as _model  # noqa: E402,F401
from fieldtest.cli import monitor as _monitor  # noqa: E402,F401
from fieldtest.cli import report as _report  # noqa: E402,F401
from fieldtest.cli import sim as _sim  # noqa: E402,F401
from fieldtest.cli import verify as _verify  # noqa: E402,F401
