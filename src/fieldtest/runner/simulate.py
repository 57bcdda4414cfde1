"""Simulated campaigns: scenario files in, run folders and ground-truth files out."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

from fieldtest.errors import ConfigError
from fieldtest.io.runconfig import read_toml
from fieldtest.io.store import write_json
from fieldtest.io.validation import validated
from fieldtest.io.vehicles import load_vehicle, resolve_vehicle, search_path
from fieldtest.io.writers import FORMATS, SourceData, write_run
from fieldtest.sim.scenario import Scenario, SimulatedRun, simulate_run

#: Wall-clock time of the first simulated run's wheelset clock zero.
EPOCH = dt.datetime(2016, 5, 12, 14, 3, 11, 250000)
TRUTH_DIR = "truth"


def load_campaign(path: Path) -> list[tuple[Scenario, str]]:
    """A scenario file: ``[defaults]`` plus ``[[runs]]``; each run may set ``format``.

    Raises
    ------
    ConfigError
        When the file is not TOML or a run does not fit the scenario schema.
    """
    data = read_toml(path)
    unknown = set(data) - {"defaults", "runs", "description"}
    if unknown:
        raise ConfigError(f"unknown top-level key(s) {sorted(unknown)}; expected [defaults] and [[runs]]", file=str(path))
    defaults = data.get("defaults", {})
    out = []
    for i, run in enumerate(data.get("runs", [])):
        merged = {**defaults, **run}
        fmt = merged.pop("format", "csv")
        if fmt not in FORMATS:
            raise ConfigError(f"runs[{i}].format {fmt!r} is not one of {FORMATS}", file=str(path))
        out.append((validated(Scenario, merged, file=str(path), prefix=f"runs[{i}]: "), fmt))
    if not out:
        raise ConfigError("has no [[runs]]", file=str(path))
    return out


def write_simulation(sim: SimulatedRun, out_dir: Path, *, fmt: str, vehicle_ref: str, epoch: dt.datetime = EPOCH) -> Path:
    """Write ``sim`` as ``out_dir/<run_id>/`` plus ``out_dir/truth/<run_id>.json``."""
    scn = sim.scenario
    wheelset = SourceData(sim.wheelset_time_s, sim.wheelset, start=epoch)
    posture = SourceData(sim.posture_time_s, sim.posture,
                         start=epoch + dt.timedelta(seconds=sim.posture_start_offset_s))
    description = scn.description or (
        f"simulated case {scn.case} at {scn.speed_kmh:g} km/h on {vehicle_ref}, seed {scn.seed}")
    folder = write_run(out_dir / scn.run_id, {"wheelset": wheelset, "posture": posture}, fmt=fmt,
                       leeward_side=scn.leeward_side, vehicle=vehicle_ref, run_id=scn.run_id,
                       train_speed_kmh=scn.speed_kmh, description=description, binary_dtype="float32",
                       csv_decimals=6)
    write_json(out_dir / TRUTH_DIR / f"{scn.run_id}.json", {**sim.truth, "format": fmt})
    return folder


def simulate_to(scenario: Scenario, out_dir: Path, *, fmt: str, vehicles_dirs: tuple[Path, ...] = ()) -> Path:
    """Resolve the scenario's vehicle, simulate and write the run. Returns the run folder."""
    path = resolve_vehicle(scenario.vehicle, search=search_path(vehicles_dirs))
    vehicle = load_vehicle(path)
    ref = scenario.vehicle if path.parent.name == "vehicles" and path.stem == scenario.vehicle else str(path)
    return write_simulation(simulate_run(vehicle, scenario), out_dir, fmt=fmt, vehicle_ref=ref)
