"""Unit conversion at ingest, with pint. Units are converted once, here, and never again."""

from __future__ import annotations

from functools import lru_cache

from fieldtest.core.signals import KIND_UNITS, SIGNALS
from fieldtest.errors import UnitError


def _pint():
    """pint, imported without dask where this process has not imported dask already.

    When dask is installed (the ``dask`` extra), importing pint imports ``dask.base`` too,
    with jinja2, yaml and toolz: 0.3-0.4 s in every process that converts a unit, a quarter
    of the ingest of a one-hour Parquet source. pint only wants it to recognise dask arrays,
    and fieldtest never gives pint one. For the import, ``sys.modules`` holds None for dask,
    which makes ``importlib.util.find_spec('dask')``, pint's test, say that dask is absent;
    the entry is removed right after, so that dask itself still imports.
    """
    import sys

    if "pint" in sys.modules or "dask" in sys.modules:
        import pint

        return pint
    sys.modules["dask"] = None
    try:
        import pint
    finally:
        if "dask" in sys.modules and sys.modules["dask"] is None:
            del sys.modules["dask"]
    return pint


@lru_cache(maxsize=1)
def registry():
    """The shared pint registry, built once per process.

    Parsing pint's definitions takes about 0.17 s; pint's own cache of the parsed definitions
    (in the user's cache folder) makes it about 0.04 s. Where that folder cannot be used,
    the definitions are parsed.
    """
    pint = _pint()

    try:
        return pint.UnitRegistry(cache_folder=":auto:")
    except Exception:  # noqa: BLE001 - any failure of the cache only costs the parsing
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
    ureg = registry()
    pint = _pint()
    target = KIND_UNITS[kind][0]
    if kind == "acceleration" and unit.strip() == "g":
        raise UnitError("unit 'g' is the gram, a mass; for standard gravity (9.80665 m/s²) write 'g0'", value=unit)
    try:
        parsed = ureg.Unit(unit)
    except _unparsable() as exc:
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


#: Unit strings that say a column holds raw counts, not a physical quantity.
RAW_COUNTS = frozenset({"count", "counts", "cnt", "cts", "digit", "digits", "lsb", "raw", "adc", "bit", "bits"})
#: How acquisition systems spell units that pint spells otherwise.
_ALIASES = {"Volts": "V", "Volt": "V", "volts": "V", "m/s2": "m/s^2", "m/s²": "m/s^2", "mm/s2": "mm/s^2",
            "kmh": "km/h", "kph": "km/h"}


def declared_unit(text: str | None, kind: str) -> str | None:
    """A unit as a file declares it (units row, TDMS ``unit_string``, MDF4 unit), in pint's spelling.

    Brackets are dropped (``[kN]``), empty or dimensionless marks give None, and an
    acceleration declared in ``g`` means standard gravity, as every DAQ means it.
    """
    if text is None:
        return None
    unit = text.strip().strip("[]()").strip()
    if unit in ("", "-", "1", "none", "None", "n/a", "NA"):
        return None
    if kind == "acceleration" and unit.lower() == "g":
        return "g0"
    return _ALIASES.get(unit, unit)


def _unparsable() -> tuple[type[Exception], ...]:
    """What pint raises on a string that is no unit (its parser is not consistent about it)."""
    pint = _pint()
    return (pint.errors.UndefinedUnitError, AttributeError, ValueError, TypeError, AssertionError)


def _knows(unit: str) -> bool:
    try:
        registry().Unit(unit)
    except _unparsable():
        return False
    return True


def resolve_unit(signal: str, unit: str | None, declared: str | None, *, scaled: bool, key: str
                 ) -> tuple[str, str | None]:
    """The unit a channel is converted from, and a warning (or None), from run.toml and the file.

    Parameters
    ----------
    unit
        ``unit`` in run.toml, or None.
    declared
        The unit the file declares for the column, or None.
    scaled
        run.toml gives ``scale``/``offset``: the file's unit is then that of the raw values.
    key
        The run.toml table of the channel, named in every message.

    Raises
    ------
    UnitError
        No unit anywhere; raw counts without a scale; a declared unit of another dimension
        than run.toml's, or another angle unit (deg against rad).
    """
    kind = SIGNALS[signal].kind
    normal = declared_unit(declared, kind)
    if scaled:
        if unit is None:
            raise UnitError(f"has scale or offset but no unit: set unit in {key} to the unit of raw × scale + offset")
        signal_conversion(signal, unit)
        return unit, None
    if normal is not None and normal.lower() in RAW_COUNTS:
        raise UnitError(f"the file declares raw counts ({declared!r}), not a physical unit",
                        hint=f"Set scale and offset in {key} (physical = raw × scale + offset) and unit.")
    if normal is not None and normal.lower() == "grad":  # German exports mean degrees; pint reads gradians
        if unit is None:
            raise UnitError(f"the file declares unit {declared!r}, which German exports use for degrees and pint "
                            f"reads as gradians. Set unit in {key} ('deg' or 'gon')")
        return unit, None
    if unit is None:
        if normal is None:
            raise UnitError(f"has no unit: run.toml gives none and the file declares none. Set unit in {key}")
        if not _knows(normal):
            raise UnitError(f"the file declares unit {declared!r}, which fieldtest does not know. Set unit in {key}")
        try:
            signal_conversion(signal, normal)
        except UnitError as exc:
            raise UnitError(f"the file declares unit {declared!r}: {exc.message}", hint=f"Check the column in {key}.") from exc
        return normal, None
    ours = signal_conversion(signal, unit)
    if normal is None or normal == unit:
        return unit, None
    if not _knows(normal):
        return unit, f"the file declares unit {declared!r}, which fieldtest does not know; run.toml's {unit!r} is used"
    try:
        theirs = signal_conversion(signal, normal)
    except UnitError:
        theirs = None
    if theirs is None or not all(abs(a - b) <= 1e-9 * max(1.0, abs(a)) for a, b in zip(ours, theirs, strict=True)):
        raise UnitError(f"the file declares {signal} in {declared!r} but run.toml says unit = {unit!r}",
                        hint=f"Fix unit in {key}, or the column, so that the two agree.")
    return unit, None
