"""``fieldtest coefficients`` and ``fieldtest predict``: the calibration model and monitoring."""

from __future__ import annotations

import json
from pathlib import Path

import click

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
from fieldtest.cli.main import cli


@cli.command(context_settings=CONTEXT_SETTINGS)
@click.argument("vehicle")
@vehicles_option
@json_option
@verbose_option
@handle_errors
def coefficients(vehicle: str, vehicles_dirs: tuple[Path, ...], as_json: bool, verbose: bool) -> None:
    """Analytic C, E, H and I of a VEHICLE: a name (crh380a) or a vehicle file (docs/model.md, Eqs. 17-25).

    C and I in closed form; E and H from the bogie frame's equilibrium, both in closed form
    and by a numerical static solve, which must agree. docs/vehicles.md says how to write a
    vehicle file.

    \b
    Examples:
      fieldtest coefficients crh2-paper --json
      fieldtest coefficients my-vehicles/ice3-trailer.toml
    """
    from fieldtest.core.analytic import closed_form, static_solve
    from fieldtest.io.vehicles import load_vehicle, resolve_vehicle, search_path

    vehicle_file = resolve_vehicle(vehicle, search=search_path(vehicles_dirs), relative_to=Path.cwd())
    vehicle = load_vehicle(vehicle_file)
    cf, ns = closed_form(vehicle), static_solve(vehicle)
    doc = {"vehicle": vehicle.name, "file": str(vehicle_file), **cf.to_dict(),
           "static_solve": {k: ns.to_dict()[k] for k in ("C_per_deg", "E_per_m", "H_per_ms2", "I_per_ms2")},
           "sign_convention": "H and I as the paper's Eq. (18) prints them (inertia terms with a plus sign)"}
    if as_json:
        click.echo(json.dumps(doc, indent=2))
        return
    click.echo(f"{vehicle.name} (P_st = {cf.P_st_N / 1e3:.2f} kN)")
    for key, label in (("C_per_deg", "C  /deg"), ("E_per_m", "E  /m"), ("H_per_ms2", "H  /(m/s²)"),
                       ("I_per_ms2", "I  /(m/s²)")):
        click.echo(f"  {label:<11} {getattr(cf, key):10.5g}   (static solve {getattr(ns, key):10.5g})")


@cli.command(context_settings=CONTEXT_SETTINGS)
@raw_argument
@click.option("--coefficients", "coefficients_file", required=True,
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="coefficients.json written by `fieldtest run` for the calibration campaign.")
@out_option
@click.option("--warning-level", type=float, default=0.6, show_default=True,
              help="|D̂| that raises a warning (below --limit).")
@click.option("--limit", type=float, default=0.8, show_default=True, help="|D̂| limit.")
@click.option("--strict", is_flag=True,
              help="Refuse coefficients from calibration runs that disagree (exit 1) instead of warning.")
@click.option("--memory-mb", type=click.FloatRange(min=256), default=1024.0, show_default=True,
              help="Memory a run may take: a long log is processed in blocks that fit it (pipeline.memory_mb).")
@wait_option
@json_option
@verbose_option
@handle_errors
def predict(raw: Path, coefficients_file: Path, out: Path, warning_level: float, limit: float, strict: bool,
            memory_mb: float, wait: bool, as_json: bool, verbose: bool) -> None:
    """Estimate D from posture alone, for every run folder under RAW.

    Applies calibrated coefficients to the posture log (roll and lateral), low-passed as in
    calibration, with a prediction interval from the calibration residuals, and flags
    stretches where |D̂| exceeds the warning level and the limit. Each run writes
    OUT/<run_id>/results.json and OUT/<run_id>/predict/predicted.parquet. Times are seconds on
    the posture clock. A wheelset source, if present, is ignored.

    \b
    Example:
      fieldtest predict data/service --coefficients reports/sample/coefficients.json --out reports/service
    """
    from fieldtest.runner.campaign_runs import check_out_dir, load_coefficients, predict_campaign, predict_params
    from fieldtest.runner.outlock import out_lock
    from fieldtest.stages.predict import disagreement

    with usage_errors():  # before anything is written
        check_out_dir(raw, out)
        doc = load_coefficients(coefficients_file, strict=strict)
        params = predict_params(doc, warning_level=warning_level, limit=limit, memory_mb=memory_mb)
    if why := disagreement(doc):  # every run's results.json carries it too
        click.echo(f"fieldtest predict: warning: {why}", err=True)
    with out_lock(out, wait=wait), usage_errors():
        outcomes = predict_campaign(raw, out, params=params)
    echo_outcomes(outcomes, as_json=as_json, verbose=verbose, out=out)
