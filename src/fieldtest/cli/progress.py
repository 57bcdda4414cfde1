"""Progress and logs for long commands: a rich progress bar on a terminal, plain lines otherwise,
and one log file per campaign output (``OUT/fieldtest.log``)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from fieldtest.runner.log import CampaignLog, outcome_line


class Reporter:
    """Receives stage and run events from the runner and shows them."""

    def __init__(self, out: Path, *, n_runs: int, n_stages: int, verbose: bool = False, quiet: bool = False) -> None:
        self.out = out
        self.verbose = verbose
        self.quiet = quiet
        self.tty = sys.stderr.isatty() and not quiet
        self.t0 = time.perf_counter()
        self.log = CampaignLog(out)
        self.log.write(f"start: {n_runs} run(s) into {out}")
        self.progress = None
        if self.tty:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self.progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                     TimeElapsedColumn(), console=Console(stderr=True), transient=True)
            self.progress.start()
            self.runs_task = self.progress.add_task("runs", total=n_runs)
            self.stage_task = self.progress.add_task("stages", total=n_stages)

    def stage(self, run_id: str, stage: str, status: str) -> None:
        line = f"{run_id} {stage} {status}"
        self.log.write(line)
        if self.progress is not None:
            if status == "start":
                self.progress.update(self.stage_task, description=f"{run_id}: {stage}")
            else:
                self.progress.advance(self.stage_task)
        elif self.verbose and not self.quiet:
            click.echo(line, err=True)

    def run_done(self, outcome) -> None:
        self.log.write(outcome_line(outcome))
        if self.progress is not None:
            self.progress.advance(self.runs_task)
            self.progress.reset(self.stage_task)

    def close(self, outcomes) -> None:
        if self.progress is not None:
            self.progress.stop()
        n_ok = sum(o.ok for o in outcomes)
        n_skip = sum(bool(o.ok and not o.ran) for o in outcomes)
        self.log.write(f"done: {n_ok} ok, {len(outcomes) - n_ok} failed, {n_skip} unchanged, "
                       f"{time.perf_counter() - self.t0:.1f} s")
        self.log.close()

    def summary_table(self, outcomes) -> None:
        """The closing table: per run and in total, on a terminal with rich."""
        total = time.perf_counter() - self.t0
        if not self.tty:
            return
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"fieldtest: {self.out}", title_justify="left")
        for col in ("run", "status", "stages run", "stages skipped", "time (s)"):
            table.add_column(col)
        for o in outcomes:
            table.add_row(o.run_id, "[green]ok[/]" if o.ok else "[red]failed[/]", str(len(o.ran)), str(len(o.skipped)),
                          f"{o.seconds:.2f}")
        n_ok = sum(o.ok for o in outcomes)
        n_unchanged = sum(bool(o.ok and not o.ran) for o in outcomes)
        table.add_row("total", f"{n_ok} ok, {len(outcomes) - n_ok} failed", "", f"{n_unchanged} unchanged",
                      f"{total:.2f}")
        Console(stderr=True).print(table)
