"""``fieldtest simulate`` and ``fieldtest cwc``: the crosswind–vehicle simulator."""

from __future__ import annotations

import json
from pathlib import Path

import click

from fieldtest.cli.common import (
    CONTEXT_SETTINGS,
    handle_errors,
    json_option,
    usage_errors,
    vehicles_option,
    verbose_option,
)
from fieldtest.cli.main import cli

FORMAT_CHOICES = ("csv", "csv-eu", "parquet", "tdms", "mdf4")


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--scenario", "scenario_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="A scenario file with [defaults] and [[runs]]: simulate a whole campaign.")
@click.option("--case", type=click.Choice(["A", "B", "field"]), default="A", show_default=True,
              help="Table 1 Case A (two gusts), Case B (reversed second gust), or a 'field' run.")
@click.option("--speed-kmh", type=float, default=250.0, show_default=True)
@click.option("--duration-s", type=float, default=60.0, show_default=True)
@click.option("--vehicle", default="crh380a", show_default=True, help="Vehicle name or path to a vehicle file.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--format", "fmt", type=click.Choice(FORMAT_CHOICES), default="csv", show_default=True)
@click.option("--run-id", default="SIM01", show_default=True)
@click.option("--leeward", type=click.Choice(["right", "left"]), default="right", show_default=True)
@click.option("--pulse/--no-pulse", default=False, show_default=True, help="Record a shared sync pulse.")
@vehicles_option
@json_option
@verbose_option
@handle_errors
def simulate(out_dir: Path, scenario_file: Path | None, case: str, speed_kmh: float, duration_s: float, vehicle: str,
             seed: int, fmt: str, run_id: str, leeward: str, pulse: bool, vehicles_dirs: tuple[Path, ...],
             as_json: bool, verbose: bool) -> None:
    """Simulate field-test runs with known truth into OUT_DIR.

    Each run becomes OUT_DIR/<run_id>/ (a run folder as docs/run-toml.md describes it) and its ground
    truth OUT_DIR/truth/<run_id>.json (clock offset and drift, clean-signal coefficients,
    modal frequencies, spectral peaks, peaks of D and their CerrD). Same seed, same bytes.

    \b
    Examples:
      fieldtest simulate /tmp/sim --case B --leeward left --vehicle crh2-paper
      fieldtest simulate data/raw/sample --scenario configs/scenarios/sample.toml
    """
    from fieldtest.io.validation import validated
    from fieldtest.runner.simulate import load_campaign, simulate_to
    from fieldtest.sim.scenario import Scenario

    options = {"run_id": run_id, "case": case, "speed_kmh": speed_kmh, "duration_s": duration_s, "vehicle": vehicle,
               "seed": seed, "leeward_side": leeward, "artefacts": {"pulse": pulse}}
    with usage_errors():  # a bad scenario file or option, before anything is written
        runs = load_campaign(scenario_file) if scenario_file is not None else [(validated(Scenario, options), fmt)]
    written = []
    for scenario, run_fmt in runs:
        folder = simulate_to(scenario, out_dir, fmt=run_fmt, vehicles_dirs=vehicles_dirs)
        truth = json.loads((out_dir / "truth" / f"{scenario.run_id}.json").read_text())
        written.append({"run_id": scenario.run_id, "folder": str(folder), "format": run_fmt,
                        "D_max": truth["D_max"], "roll_dominant_hz": (truth["spectra"]["roll"] or {}).get("dominant_hz")})
    if as_json:
        click.echo(json.dumps(written, indent=2))
    else:
        for w in written:
            click.echo(f"{w['run_id']:<10} {w['format']:<8} peak |D| {w['D_max']:.3f}  "
                       f"roll {w['roll_dominant_hz']:.3f} Hz  -> {w['folder']}")


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.option("--vehicle", required=True, help="Vehicle name or path to a vehicle file.")
@click.option("--limit", type=click.FloatRange(min=0, min_open=True), default=0.8, show_default=True,
              help="Limit of |D|.")
@click.option("--speeds-kmh", default="100:350:25", show_default=True, help="START:STOP:STEP of train speeds.")
@click.option("--wind-angle-deg", type=float, default=0.0, show_default=True, help="Wind angle from the track normal.")
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path), default=Path("."), show_default=True,
              help="Folder for cwc.csv, cwc.json and cwc.svg.")
@vehicles_option
@json_option
@verbose_option
@handle_errors
def cwc(vehicle: str, limit: float, speeds_kmh: str, wind_angle_deg: float, out: Path,
        vehicles_dirs: tuple[Path, ...], as_json: bool, verbose: bool) -> None:
    """Characteristic wind curve: critical gust speed against train speed.

    For each train speed, finds the peak speed of a single gust (0.3 s ramp, 0.3 s hold, from a
    mean wind of half the peak) at which the peak |D| reaches LIMIT. Writes cwc.csv,
    cwc.json and cwc.svg into --out.

    \b
    Example:
      fieldtest cwc --vehicle crh380a --out reports/cwc
    """
    import numpy as np

    from fieldtest.io.store import write_bytes, write_json
    from fieldtest.io.vehicles import load_vehicle, resolve_vehicle, search_path
    from fieldtest.report.figures import cwc_figure
    from fieldtest.sim.cwc import characteristic_wind_curve

    try:
        start, stop, step = (float(p) for p in speeds_kmh.split(":"))
    except ValueError as exc:
        raise click.BadParameter(f"{speeds_kmh!r} is not START:STOP:STEP", param_hint="--speeds-kmh") from exc
    if not (0 < start <= stop and step > 0):
        raise click.BadParameter("need 0 < START <= STOP and STEP > 0", param_hint="--speeds-kmh")
    veh = load_vehicle(resolve_vehicle(vehicle, search=search_path(vehicles_dirs)))
    points = characteristic_wind_curve(veh, np.arange(start, stop + step / 2, step), limit=limit,
                                       wind_angle_deg=wind_angle_deg)
    rows = [{"train_speed_kmh": p.train_speed_kmh, "critical_wind_ms": p.critical_wind_ms} for p in points]
    doc = {"vehicle": veh.name, "limit": limit, "wind_angle_deg": wind_angle_deg, "points": rows}
    csv = "train_speed_kmh,critical_wind_ms\n" + "".join(
        f"{r['train_speed_kmh']:g},{'' if r['critical_wind_ms'] is None else round(r['critical_wind_ms'], 2)}\n"
        for r in rows)
    write_bytes(out / "cwc.csv", csv.encode())
    write_json(out / "cwc.json", doc)
    write_bytes(out / "cwc.svg", cwc_figure(points, vehicle_name=veh.name, limit=limit).data)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        click.echo(csv, nl=False)
