"""The canonical signals of run.toml (docs/run-toml.md) and the internal unit of each.

Inside fieldtest every quantity is SI, except that angles stay in degrees (the paper's unit
for C). Each internal column name ends in its unit, so ``roll_deg`` can never be mistaken
for radians and ``lateral_m`` never for millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Internal unit of each physical kind, as a pint unit string, and the suffix it gives names.
KIND_UNITS: dict[str, tuple[str, str]] = {
    "force": ("N", "N"),
    "acceleration": ("m/s^2", "mps2"),
    "length": ("m", "m"),
    "velocity": ("m/s", "mps"),
    "voltage": ("V", "V"),
    "angle": ("deg", "deg"),
}


@dataclass(frozen=True)
class Signal:
    """A canonical signal: its name in run.toml, physical kind and where it may come from."""

    name: str
    kind: str
    sources: tuple[str, ...]
    required_in: tuple[str, ...] = ()

    @property
    def unit(self) -> str:
        """Internal pint unit string."""
        return KIND_UNITS[self.kind][0]

    @property
    def column(self) -> str:
        """Internal column name, e.g. ``P_left_N`` or ``roll_deg``."""
        return f"{self.name}_{KIND_UNITS[self.kind][1]}"


def _signals(*rows: Signal) -> dict[str, Signal]:
    return {s.name: s for s in rows}


_W, _P, _WIND = ("wheelset",), ("posture",), ("wheelset", "posture", "wind")

SIGNALS: dict[str, Signal] = _signals(
    Signal("P_left", "force", _W, _W),
    Signal("P_right", "force", _W, _W),
    Signal("Q_left", "force", _W),
    Signal("Q_right", "force", _W),
    Signal("ay_bogie", "acceleration", _W),
    Signal("ay_wheelset", "acceleration", _W),
    Signal("dz_sec_left", "length", _W),
    Signal("dz_sec_right", "length", _W),
    Signal("dz_pri_left", "length", _W),
    Signal("dz_pri_right", "length", _W),
    Signal("dy_sec", "length", _W),
    Signal("dy_pri", "length", _W),
    Signal("speed", "velocity", _W),
    Signal("position", "length", _W),
    Signal("sync", "voltage", ("wheelset", "posture")),
    Signal("roll", "angle", _P, _P),
    Signal("lateral", "length", _P, _P),
    Signal("yaw", "angle", _P),
    Signal("pitch", "angle", _P),
    Signal("vertical", "length", _P),
    Signal("wind_speed", "velocity", _WIND),
    Signal("wind_direction", "angle", _WIND),
)

#: Source names run.toml may declare.
SOURCES = ("wheelset", "posture", "wind")

TIME_COLUMN = "time_s"


def required_signals(source: str) -> list[str]:
    """Canonical signals that a source must provide."""
    return [s.name for s in SIGNALS.values() if source in s.required_in]


def signals_for(source: str) -> list[str]:
    """Canonical signals that a source may provide."""
    return [s.name for s in SIGNALS.values() if source in s.sources]
