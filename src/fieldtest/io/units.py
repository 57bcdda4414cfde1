"""Unit conversion at ingest, with pint. Units are converted once, here, and never again."""

from __future__ import annotations

from functools import lru_cache

from fieldtest.core.signals import KIND_UNITS, SIGNALS
from fieldtest.errors import UnitError


@lru_cache(maxsize=1)
def registry():
    """The shared pint registry (built once: it takes a few hundred milliseconds)."""
    import pint

    return pint.UnitRegistry()


def _is_angle(unit) -> bool:
    # pint treats angles as dimensionless; an angle unit is one whose root unit is the radian.
    ureg = registry()
    root = ureg.Quantity(1.0, unit).to_root_units()
    return root.units == ureg.radian


@lru_cache(maxsize=256)
def conversion(unit: str, kind: str) -> tuple[float, float]:
    """Affine map from ``unit`` to the internal unit of ``kind``: ``internal = a * value + b``.

    Raises
    ------
    UnitError
        When pint does not know ``unit`` or it is not a unit of ``kind``.
    """
    import pint

    ureg = registry()
    target = KIND_UNITS[kind][0]
    try:
        parsed = ureg.Unit(unit)
    except (pint.errors.UndefinedUnitError, AttributeError, ValueError, TypeError, AssertionError) as exc:
        raise UnitError(f"unit {unit!r} is not a unit pint knows (expected a {kind} unit such as {target!r})") from exc
    if kind == "angle" and not _is_angle(parsed):
        raise UnitError(f"unit {unit!r} is not an angle (expected a unit such as 'deg' or 'rad')", value=unit)
    try:
        zero = ureg.Quantity(0.0, parsed).to(target).magnitude
        one = ureg.Quantity(1.0, parsed).to(target).magnitude
    except pint.errors.DimensionalityError as exc:
        dim = str(parsed.dimensionality)
        raise UnitError(
            f"unit {unit!r} has dimension {dim}, which is not a {kind} (expected a unit such as {target!r})",
            value=unit,
        ) from exc
    return float(one - zero), float(zero)


def signal_conversion(signal: str, unit: str) -> tuple[float, float]:
    """:func:`conversion` for a canonical signal name."""
    return conversion(unit, SIGNALS[signal].kind)
