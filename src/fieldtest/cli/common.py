"""What every command shares: error handling, --verbose, --json, outcome printing.

This module imports only click and the standard library, so ``fieldtest --help`` stays fast.
"""

from __future__ import annotations

import contextlib
import json
import sys
import traceback
from collections.abc import Callable, Iterator
from functools import wraps
from pathlib import Path

import click

CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"], "max_content_width": 100}

verbose_option = click.option("--verbose", "-v", is_flag=True, help="Show tracebacks and more detail.")
json_option = click.option("--json", "as_json", is_flag=True, help="Print the outcome as JSON.")
wait_option = click.option("--wait", is_flag=True,
                           help="If another fieldtest is writing OUT, wait for it (default: exit 75 at once).")
out_option = click.option(
    "--out", "-o", "out", type=click.Path(file_okay=False, path_type=Path), required=True,
    help="Output folder; each run writes OUT/<run_id>/.",
)
raw_argument = click.argument("raw", type=click.Path(exists=True, file_okay=False, path_type=Path))
vehicles_option = click.option(
    "--vehicles", "vehicles_dirs", multiple=True, type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="Folder of vehicle files, searched first (repeatable); then the campaign folder's vehicles/, "
         "the folders in FIELDTEST_VEHICLES, and the vehicles that ship with fieldtest.",
)


@contextlib.contextmanager
def quiet_libraries(verbose: bool) -> Iterator[None]:
    """Without --verbose, stderr carries fieldtest's own lines only: no RuntimeWarning, no library log lines."""
    if verbose:
        yield
        return
    from fieldtest.io.quiet import quiet

    with quiet("asammdf", "nptdms", "distributed"):
        yield


def handle_errors(func: Callable) -> Callable:
    """Turn fieldtest errors, and any other error, into one ``Error: ...`` line and exit 1;
    tracebacks only with --verbose."""

    @wraps(func)
    def wrapper(*args, **kwargs):
        from fieldtest.errors import BusyError, FieldtestError

        verbose = kwargs.get("verbose", False)
        try:
            with quiet_libraries(verbose):
                return func(*args, **kwargs)
        except BusyError as exc:
            busy = click.ClickException(str(exc))
            busy.exit_code = 75  # EX_TEMPFAIL: try again later
            raise busy from exc
        except FieldtestError as exc:
            if verbose:
                traceback.print_exc()
            raise click.ClickException(str(exc)) from exc
        except BrokenPipeError:
            raise  # the reader of the output has gone: not an error (the command group ends quietly)
        except (OSError, MemoryError) as exc:
            if verbose:
                traceback.print_exc()
            raise click.ClickException(f"{type(exc).__name__}: {exc}") from exc
        except (click.ClickException, click.exceptions.Exit, click.Abort):
            raise  # click's own: a usage error, an exit status, Ctrl-C
        except Exception as exc:  # a bug in fieldtest: one line, and the traceback with --verbose
            if verbose:
                traceback.print_exc()
            raise click.ClickException(f"internal error ({type(exc).__name__}: {exc}); run the command again with "
                                       "--verbose for the traceback, and report it") from exc

    return wrapper


@contextlib.contextmanager
def usage_errors() -> Iterator[None]:
    """A bad configuration (no run folders, a bad parameter or coefficients file) is a usage error: exit 2."""
    from fieldtest.errors import ConfigError

    try:
        yield
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc


def echo_outcomes(outcomes, *, as_json: bool, verbose: bool, out: Path | None = None) -> None:
    """Print one line per run (or JSON) and exit 0 when every run is ok, else 1."""
    if as_json:
        click.echo(json.dumps([_outcome_dict(o) for o in outcomes], indent=2))
    else:
        for o in outcomes:
            if o.ok:
                note = f"  {len(o.warnings)} warning(s)" if o.warnings else ""
                what = "unchanged" if not o.ran and o.skipped else f"ran {len(o.ran)} stage(s)"
                click.echo(f"{o.run_id:<16} ok      {o.seconds:6.2f} s  {what}{note}")
            else:
                first = o.errors[0] if o.errors else {"stage": "?", "message": "failed"}
                click.echo(f"{o.run_id:<16} FAILED  {first['stage']}: {first['message']}")
            if verbose:
                for w in o.warnings:
                    click.echo(f"{'':<16} warning: {w}")
                if o.traceback:
                    click.echo(o.traceback, err=True)
        n_bad = sum(not o.ok for o in outcomes)
        where = f"; results in {out}" if out else ""
        click.echo(f"{len(outcomes)} run(s): {len(outcomes) - n_bad} ok, {n_bad} failed{where}")
    sys.exit(0 if all(o.ok for o in outcomes) else 1)


def _outcome_dict(o) -> dict:
    return {"run_id": o.run_id, "run_dir": o.run_dir, "status": o.status, "errors": o.errors,
            "warnings": o.warnings, "seconds": round(o.seconds, 3), "ran": o.ran, "skipped": o.skipped}
