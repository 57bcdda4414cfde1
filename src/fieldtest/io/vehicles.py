"""Vehicle files: find them by name or path, parse and validate them."""

from __future__ import annotations

import os
from pathlib import Path

from fieldtest.core.vehicle import Vehicle
from fieldtest.data import data_path
from fieldtest.errors import ConfigError
from fieldtest.io.runconfig import read_toml
from fieldtest.io.suggest import did_you_mean
from fieldtest.io.validation import validated

#: The vehicles that ship inside the package.
DEFAULT_DIR = data_path("vehicles")
#: An environment variable naming more vehicle folders (separated like PATH).
ENV_VAR = "FIELDTEST_VEHICLES"


def search_path(given: tuple[Path, ...] = (), *, campaign: Path | None = None) -> tuple[Path, ...]:
    """Where vehicles are looked for, in order: ``--vehicles`` folders, the campaign's ``vehicles/``,
    ``FIELDTEST_VEHICLES``, then the vehicles that ship with fieldtest."""
    env = tuple(Path(p) for p in os.environ.get(ENV_VAR, "").split(os.pathsep) if p)
    local = (campaign / "vehicles",) if campaign is not None and (campaign / "vehicles").is_dir() else ()
    return tuple(dict.fromkeys([*given, *local, *env, DEFAULT_DIR]))


def load_vehicle(path: Path) -> Vehicle:
    """Parse a vehicle TOML file.

    Raises
    ------
    ConfigError
        When the file cannot be read, is not TOML, or does not match the schema.
    """
    data = read_toml(path)
    return validated(Vehicle, data, file=str(path))


def resolve_vehicle(name: str, *, search: tuple[Path, ...] = (), relative_to: Path | None = None) -> Path:
    """The file a run's ``vehicle`` names: a path (relative to the run folder) or a name in a vehicles folder.

    Names are looked up in ``search`` (see :func:`search_path`) and then in the packaged vehicles.

    Raises
    ------
    ConfigError
        When nothing matches, with the names that are available.
    """
    candidate = Path(name)
    if candidate.suffix == ".toml" or len(candidate.parts) > 1:
        path = (relative_to / candidate) if relative_to and not candidate.is_absolute() else candidate
        if path.is_file():
            return path
        raise ConfigError(f"vehicle file {name!r} not found", file=str(path))
    folders = list(dict.fromkeys([*search, DEFAULT_DIR]))
    for folder in folders:
        path = folder / f"{name}.toml"
        if path.is_file():
            return path
    known = sorted({p.stem for f in folders if f.is_dir() for p in f.glob("*.toml")})
    raise ConfigError(f"vehicle {name!r} is not in {', '.join(map(str, folders))}. {did_you_mean(name, known)}",
                      hint=f"Give a vehicle file's path, or a folder with --vehicles, {ENV_VAR} or a vehicles/ "
                           "folder in the campaign folder.")
