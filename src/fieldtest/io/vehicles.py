"""Vehicle files: find them by name or path, parse and validate them."""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from fieldtest.core.vehicle import Vehicle
from fieldtest.errors import ConfigError
from fieldtest.io.runconfig import _format_error, read_toml
from fieldtest.io.suggest import did_you_mean

#: The vehicles that ship with fieldtest (configs/vehicles in the repository).
DEFAULT_DIR = Path(__file__).resolve().parents[3] / "configs" / "vehicles"


def load_vehicle(path: Path) -> Vehicle:
    """Parse a vehicle TOML file.

    Raises
    ------
    ConfigError
        When the file cannot be read, is not TOML, or does not match the schema.
    """
    data = read_toml(path)
    try:
        return Vehicle.model_validate(data)
    except ValidationError as exc:
        raise ConfigError("; ".join(_format_error(e, Vehicle) for e in exc.errors()), file=str(path)) from exc


def resolve_vehicle(name: str, *, search: tuple[Path, ...] = (), relative_to: Path | None = None) -> Path:
    """The file a run's ``vehicle`` names: a path (relative to the run folder) or a name in a vehicles folder.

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
    folders = [*search, DEFAULT_DIR]
    for folder in folders:
        path = folder / f"{name}.toml"
        if path.is_file():
            return path
    known = sorted({p.stem for f in folders if f.is_dir() for p in f.glob("*.toml")})
    raise ConfigError(f"vehicle {name!r} is not in {', '.join(map(str, folders))}. {did_you_mean(name, known)}")
