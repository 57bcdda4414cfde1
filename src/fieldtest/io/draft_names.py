"""Column names to canonical signals: "Roll [°]" → roll in deg, "P_li kN" → P_left in kN.

Used by ``fieldtest init`` to draft a run.toml; a match is *sure* only when the name is the
signal's own (``P_left_kN``, ``roll_deg``), else the draft marks it for checking.
"""

from __future__ import annotations

import re

from fieldtest.core.signals import SIGNALS

TIME_NAMES = re.compile(r"^(time|zeit|t|timestamp|datetime|date_time|zeitstempel|temps|tiempo|abs_time)$")

#: Units as they appear in names and units rows, in pint's spelling.
UNITS = {"kn": "kN", "n": "N", "deg": "deg", "°": "deg", "grad": "deg", "rad": "rad", "mrad": "mrad",
          "mm": "mm", "m": "m", "cm": "cm", "ms2": "m/s^2", "m/s2": "m/s^2", "m/s^2": "m/s^2", "m/s²": "m/s^2",
          "mps2": "m/s^2", "g": "g0", "g0": "g0", "kmh": "km/h", "km/h": "km/h", "kph": "km/h", "ms": "m/s",
          "m/s": "m/s", "mps": "m/s", "v": "V", "volt": "V", "volts": "V", "km": "km", "s": "s"}
TIME_UNITS = {"s": "s", "sec": "s", "ms": "ms", "us": "us", "µs": "us", "ns": "ns"}
#: Words that name a signal, each with the side words it needs (left/right), tried in order.
_SIDE = {"left": ("left", "li", "l", "links", "lh"), "right": ("right", "re", "r", "rechts", "rh")}
_WORDS: list[tuple[str, tuple[str, ...], tuple[str, ...]]] = [
    # signal, words that name it (any), words that must also appear (all groups, one of each)
    ("dz_sec", ("dzsec", "dz_sec", "dzs"), ()),
    ("dz_pri", ("dzpri", "dz_pri", "dzp"), ()),
    ("dy_sec", ("dysec", "dy_sec", "dys"), ()),
    ("dy_pri", ("dypri", "dy_pri", "dyp"), ()),
    ("ay_bogie", ("ay_bogie", "aybogie", "ay_dg", "ay_frame", "bogie", "drehgestell"), ()),
    ("ay_wheelset", ("ay_wheelset", "ay_axlebox", "ay_axle", "axlebox", "radsatz", "wheelset", "achslager"), ()),
    ("P", ("p", "fz", "q_vert", "vertical_force"), ()),
    ("Q", ("q", "fy", "lateral_force"), ()),
    ("roll", ("roll", "wank", "wankwinkel", "rollwinkel", "phi", "theta"), ()),
    ("lateral", ("lateral", "lat", "quer", "querversatz", "ycg", "y_cg", "y"), ()),
    ("yaw", ("yaw", "gier", "psi"), ()),
    ("pitch", ("pitch", "nick"), ()),
    ("vertical", ("vertical", "hub", "zcg", "z_cg", "z"), ()),
    ("speed", ("speed", "velocity", "v", "geschwindigkeit", "vehiclespeed"), ()),
    ("position", ("position", "pos", "km", "kilometre", "kilometer", "odometer"), ()),
    ("sync", ("sync", "pps", "pulse", "trigger", "ttl"), ()),
    ("wind_direction", ("wind_dir", "wind_direction", "winddir", "windrichtung"), ()),
    ("wind_speed", ("wind_speed", "windspeed", "wind_ms", "wind", "anemometer"), ()),
]


_BY_LOWER = {name.lower(): name for name in SIGNALS}
def split_name(name: str) -> tuple[str, str | None]:
    """'Roll [°]' → ('roll', 'deg'); 'P_left_kN' → ('p_left', 'kN'); 'lateral mm' → ('lateral', 'mm')."""
    text = name.strip().strip('"')
    unit = None
    bracket = re.search(r"[\[(]([^\])]+)[\])]\s*$", text)
    if bracket:
        unit = UNITS.get(bracket.group(1).strip().lower())
        text = text[: bracket.start()].strip()
    base = text.lower()
    if unit is None:
        m = re.search(r"[ _.-]([a-zµ°/0-9^²]+)$", base)
        if m and m.group(1) in UNITS and base[: m.start()]:
            unit, base = UNITS[m.group(1)], base[: m.start()]
    return base.strip(" _-."), unit


def _tokens(base: str) -> list[str]:
    return [t for t in re.split(r"[^a-z0-9]+", base) if t]


def match_signal(name: str, *, taken: set[str] = frozenset()) -> tuple[str, str | None, bool] | None:
    """The canonical signal a column name most likely holds: (signal, unit from the name, sure).

    ``sure`` is True only when the name is the signal's own (``P_left_kN``, ``roll_deg``).
    """
    base, unit = split_name(name)
    exact = _BY_LOWER.get(base.replace(" ", "_"))
    if exact is not None and exact not in taken:
        return exact, unit, True
    tokens = _tokens(base)
    joined = "_".join(tokens)
    side = next((s for s, words in _SIDE.items() if any(t in words for t in tokens[1:] or tokens)), None)
    for signal, words, _ in _WORDS:
        if not (joined in words or any(t in words for t in tokens) or any(w in joined for w in words if len(w) > 3)):
            continue
        if signal in ("P", "Q", "dz_sec", "dz_pri"):
            if side is None:
                continue
            signal = f"{signal}_{side}"
        if signal in SIGNALS and signal not in taken:
            return signal, unit, False
    return None


# --- text exports -------------------------------------------------------------------------

