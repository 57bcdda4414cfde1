"""The run's vehicle, for the stages that need its parameters."""

from __future__ import annotations

from fieldtest.core.vehicle import Vehicle
from fieldtest.errors import ConfigError
from fieldtest.io.vehicles import load_vehicle, resolve_vehicle
from fieldtest.stages.base import RunContext


def run_vehicle(ctx: RunContext) -> tuple[Vehicle | None, str | None]:
    """The vehicle run.toml names, or ``None`` and a warning saying why it is not available."""
    name = ctx.config.vehicle
    if not name:
        return None, "run.toml names no vehicle: analytic coefficients and deflection kinematics are skipped"
    try:
        return load_vehicle(resolve_vehicle(name, search=ctx.vehicles_dirs, relative_to=ctx.run_dir)), None
    except ConfigError as exc:
        return None, f"vehicle {name!r} could not be resolved ({exc}); analytic coefficients are skipped"
