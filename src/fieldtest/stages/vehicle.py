"""The run's vehicle, for the stages that need its parameters."""

from __future__ import annotations

from fieldtest.core.vehicle import Vehicle
from fieldtest.io.vehicles import load_vehicle, resolve_vehicle
from fieldtest.stages.base import RunContext


def run_vehicle(ctx: RunContext) -> Vehicle | None:
    """The vehicle run.toml names, or ``None`` when it names none.

    Raises
    ------
    ConfigError
        When the vehicle is named but cannot be found or read (the runner checks this before
        any stage runs, so that the run fails at once).
    """
    name = ctx.config.vehicle
    if not name:
        return None
    return load_vehicle(resolve_vehicle(name, search=ctx.vehicles_dirs, relative_to=ctx.run_dir))


#: The note a run without a vehicle gets.
NO_VEHICLE = "run.toml names no vehicle: the comparison with analytic coefficients is skipped"
