"""``fieldtest monitor``: D̂ on a running train from its growing posture log, with alarms."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import click

from fieldtest.cli.common import CONTEXT_SETTINGS, handle_errors, usage_errors, verbose_option
from fieldtest.cli.main import cli

POLL_S = 0.05


def _source(source: str, run_toml: Path | None, replay: Path | None):
    """The run.toml that describes the log, and the path of what to follow ('-' for stdin)."""
    from fieldtest.errors import ConfigError
    from fieldtest.io.runconfig import RUN_FILE, load_run_config

    if replay is not None:
        config = load_run_config(replay)
        return config, replay / config.sources["posture"].file
    if run_toml is None:
        here = Path(source) if source != "-" else Path.cwd()
        folder = here if here.is_dir() else here.parent
        run_toml = folder / RUN_FILE
    if not run_toml.is_file():
        missing = "" if source == "-" or Path(source).exists() else f" (and {source} does not exist, yet or at all)"
        raise ConfigError(f"no run.toml describes this log{missing}", file=str(run_toml),
                          hint="Pass --run-toml FILE: a run.toml whose [sources.posture] section describes the log.")
    return load_run_config(run_toml.parent) if run_toml.name == RUN_FILE else _config_file(run_toml), Path(source)


def _folder_note(follower, file: str) -> str:
    """What the monitor takes from a folder: its files with the suffix of run.toml's file, and whether there are any."""
    note = (f"fieldtest monitor: following {follower.folder}: its files matching {follower.pattern} (the suffix of "
            f"file = {file!r} in [sources.posture]), in name order")
    if follower.files():
        return note
    from fieldtest.io.runconfig import data_files

    others = [p.name for p in data_files(follower.folder)]
    if not others:
        return note + "; none there yet"
    shown = ", ".join(others[:3]) + (", …" if len(others) > 3 else "")
    return (note + f"; none there yet, and it holds {len(others)} other file(s) ({shown}): if the logger writes "
            "those, give file a name with their suffix")


def _config_file(path: Path):
    from fieldtest.io.runconfig import parse_run_config

    return parse_run_config(path.read_text(encoding="utf-8"), file=str(path))


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("source", required=False)
@click.option("--coefficients", "coefficients_file", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="coefficients.json of the calibration campaign.")
@click.option("--run-toml", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="run.toml whose [sources.posture] describes the log (default: the one beside SOURCE).")
@click.option("--replay", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Feed a recorded run folder's posture log through the monitor instead of following SOURCE.")
@click.option("--speed", type=click.FloatRange(min=0.01), default=1.0, show_default=True,
              help="With --replay: how many times faster than real time.")
@click.option("--from-start", is_flag=True, help="Read the log from its start, not from its current end.")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0.1, max=260), default=10.0, show_default=True,
              help="Output lines per second (each the peak of its interval).")
@click.option("--warn", type=float, default=0.6, show_default=True, help="Outer band edge of |D̂| for 'warn'.")
@click.option("--alarm", type=float, default=0.8, show_default=True, help="Outer band edge of |D̂| for 'alarm'.")
@click.option("--hysteresis", type=click.FloatRange(min=0), default=0.05, show_default=True,
              help="A state is left once the edge is this far below its level.")
@click.option("--min-duration", "min_duration_s", type=click.FloatRange(min=0), default=0.1, show_default=True,
              help="Seconds a level must hold before the state changes.")
@click.option("--on-alarm", help="Local command to run on each alarm, with the event as JSON on its stdin.")
@click.option("--out", "out_file", type=click.Path(dir_okay=False, path_type=Path),
              help="Also append the JSON lines to this file (its summary goes beside it, .summary.json).")
@click.option("--quiet", is_flag=True, help="No JSON lines on standard output (with --out) and no live display.")
@click.option("--seconds", type=click.FloatRange(min=0), help="Stop after this many seconds.")
@verbose_option
@handle_errors
def monitor(source: str | None, coefficients_file: Path, run_toml: Path | None, replay: Path | None, speed: float,
            from_start: bool, rate_hz: float, warn: float, alarm: float, hysteresis: float, min_duration_s: float,
            on_alarm: str | None, out_file: Path | None, quiet: bool, seconds: float | None, verbose: bool) -> None:
    """Estimate D live from a growing posture log, and raise the alarm.

    SOURCE is a CSV or text log the logger is writing, a folder it drops rolling files into,
    or '-' for standard input. Its dialect and channels come from a run.toml's
    [sources.posture] section. D̂ = C·θ + E·y + j is estimated causally (a trailing despike, a
    causal low-pass, the calibration's prediction band); its lag behind the posture is the
    filter's group delay, printed in the summary. Output: JSON lines at --rate, state-change
    events (ok → warn → alarm → ok), a live status line on a terminal, and a summary on exit
    (Ctrl-C or SIGTERM ends it). The source is only read.

    \b
    Examples:
      fieldtest monitor /var/log/posture/today.csv --coefficients coefficients.json --on-alarm ./notify
      fieldtest monitor --replay data/raw/sample/R03 --speed 100 --coefficients reports/sample/coefficients.json
    """
    from fieldtest.core.monitor import Alarm
    from fieldtest.errors import ConfigError
    from fieldtest.io.follow import FileFollower, FolderFollower, LineParser, LogFeed, StdinFollower
    from fieldtest.runner.campaign_runs import load_coefficients
    from fieldtest.runner.monitor import MonitorSettings, ReplayFeed, Session, estimator_for
    from fieldtest.stages.predict import disagreement

    with usage_errors():
        if source is None and replay is None:
            raise ConfigError("give SOURCE (a log, a folder or '-') or --replay RUN_DIR")
        doc = load_coefficients(coefficients_file)
        config, path = _source(source or "", run_toml, replay)
        settings = MonitorSettings(rate_hz=rate_hz, states=Alarm(warn=warn, alarm=alarm, hysteresis=hysteresis,
                                                                 min_duration_s=min_duration_s))
        estimator = estimator_for(doc, config, settings, file=str(coefficients_file))
        if replay is not None:
            feed = ReplayFeed(replay, config, speed=speed, clock=time.monotonic)
        else:
            spec = config.sources["posture"]
            parser = LineParser(spec, file=str(path), zone=config.timezone_of("posture"))
            if str(path) == "-":
                follower = StdinFollower()
            elif path.is_dir():
                follower = FolderFollower(path, f"*{Path(spec.file).suffix or '.csv'}", from_start=from_start)
                click.echo(_folder_note(follower, spec.file), err=True)
            else:
                follower = FileFollower(path, from_start=from_start)
            feed = LogFeed(follower, parser)
    sink = out_file.open("a", encoding="utf-8") if out_file else None

    def emit(line: str) -> None:
        if not quiet:
            click.echo(line)
        if sink:
            sink.write(line + "\n")
            sink.flush()

    session = Session(feed, estimator, config, settings, emit, on_alarm=on_alarm,
                      coefficients_warning=disagreement(doc))
    if session.coefficients_warning:
        click.echo(f"fieldtest monitor: warning: {session.coefficients_warning}", err=True)
    live = _display(session) if (sys.stderr.isatty() and not quiet) else None
    deadline = time.monotonic() + seconds if seconds is not None else None
    try:
        while deadline is None or time.monotonic() < deadline:
            session.step()
            if live:
                live.update(_status(session))
            if feed.done:
                session.step()
                break
            time.sleep(POLL_S)
    except KeyboardInterrupt:
        pass
    finally:
        if live:
            live.stop()
        summary = session.finish()
        feed.close()
        if sink:
            sink.close()
            Path(f"{out_file}.summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        _echo_summary(summary)


def _display(session):
    from rich.console import Console
    from rich.live import Live

    live = Live(_status(session), console=Console(stderr=True), refresh_per_second=4, transient=True)
    live.start()
    return live


def _status(session):
    from rich.text import Text

    rec = session.last or {}
    colour = {"ok": "green", "warn": "yellow", "alarm": "bold red"}[rec.get("state", "ok")]
    band = rec.get("band")
    d = "   –  " if rec.get("D_hat") is None else f"{rec['D_hat']:+.3f}"
    text = Text.assemble(("D̂ ", "bold"), d, "  band ", f"[{band[0]:+.3f}, {band[1]:+.3f}]" if band else "   –   ",
                         "  state ", (rec.get("state", "ok"), colour), f"  {session.data_rate_hz():6.0f} samples/s",
                         f"  t {rec.get('t', 0.0):9.2f} s")
    return text


def _echo_summary(summary: dict) -> None:
    states = ", ".join(f"{k} {v:.1f} s" for k, v in summary["time_in_state_s"].items())
    lat = summary["latency_s"]
    peak = summary["peaks"][0] if summary["peaks"] else None
    click.echo(f"fieldtest monitor: {summary['counts']['samples']} samples, {len(summary['events'])} state change(s); "
               f"{states}; {summary['invalid_s']:.1f} s without valid data; "
               f"largest band edge {max(peak['band'][1], -peak['band'][0]):.3f} at t = {peak['t']:.2f} s; "
               if peak else "no valid D̂; ", err=True, nl=False)
    click.echo(f"filter delay {summary['filter_delay_s']:.3f} s, processing latency median "
               f"{(lat['median'] or 0) * 1000:.1f} ms, max {(lat['max'] or 0) * 1000:.1f} ms", err=True)
