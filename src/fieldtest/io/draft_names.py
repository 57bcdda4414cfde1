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
#: The physical kind of each unit above, so that a column in kN is never taken for a displacement.
UNIT_KINDS = {"kN": "force", "N": "force", "deg": "angle", "rad": "angle", "mrad": "angle", "mm": "length",
              "m": "length", "cm": "length", "km": "length", "m/s^2": "acceleration", "g0": "acceleration",
              "km/h": "velocity", "m/s": "velocity", "V": "voltage"}
#: Words that name a signal, each with the side words it needs (left/right), tried in order.
_SIDE = {"left": ("left", "li", "l", "links", "lh"), "right": ("right", "re", "r", "rechts", "rh")}
#: The vertical and the lateral wheel force: P and Q here and in the paper; Q and Y in EN 14363.
_VERTICAL = ("fz", "vertical_force", "wheel_load", "wheelload", "radlast", "radaufstandskraft", "vertikalkraft")
_LATERAL = ("fy", "lateral_force", "querkraft", "fuehrungskraft", "guiding_force", "guidingforce")
_WORDS: list[tuple[str, tuple[str, ...]]] = [
    ("dz_sec", ("dzsec", "dz_sec", "dzs")),
    ("dz_pri", ("dzpri", "dz_pri", "dzp")),
    ("dy_sec", ("dysec", "dy_sec", "dys")),
    ("dy_pri", ("dypri", "dy_pri", "dyp")),
    ("ay_bogie", ("ay_bogie", "aybogie", "ay_dg", "ay_frame", "bogie", "drehgestell")),
    ("ay_wheelset", ("ay_wheelset", "ay_axlebox", "ay_axle", "axlebox", "radsatz", "wheelset", "achslager")),
    ("P", ("p", *_VERTICAL)),
    ("Q", ("q", *_LATERAL)),
    ("roll", ("roll", "wank", "wankwinkel", "rollwinkel", "phi", "theta")),
    ("lateral", ("lateral", "lat", "quer", "querversatz", "ycg", "y_cg", "y")),
    ("yaw", ("yaw", "gier", "psi")),
    ("pitch", ("pitch", "nick")),
    ("vertical", ("vertical", "hub", "zcg", "z_cg", "z")),
    ("speed", ("speed", "velocity", "v", "geschwindigkeit", "vehiclespeed")),
    ("position", ("position", "pos", "km", "kilometre", "kilometer", "odometer")),
    ("sync", ("sync", "pps", "pulse", "trigger", "ttl")),
    ("wind_direction", ("wind_dir", "wind_direction", "winddir", "windrichtung")),
    ("wind_speed", ("wind_speed", "windspeed", "wind_ms", "wind", "anemometer")),
]
#: The same words when a file names its forces as EN 14363 does: Q vertical, Y lateral.
_WORDS_EN14363 = [("P", ("q", *_VERTICAL)) if s == "P" else ("Q", ("y", *_LATERAL)) if s == "Q" else (s, w)
                  for s, w in _WORDS]
#: A quotient of forces (Y/Q, Q/P): a derived ratio, not a force.
_QUOTIENT = re.compile(r"(?<![a-z0-9])[pqy]\s*/\s*[pqy](?![a-z])")
#: A wheel's force named compactly, letter, wheelset number and side: Q1L, y2r.
_COMPACT = re.compile(r"^([pqy])(\d+)([lr])$")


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


_UMLAUTS = str.maketrans({"ä": "ae", "ö": "oe", "ü": "ue", "ß": "ss"})


def _tokens(base: str) -> list[str]:
    """The words of a lower-case name, umlauts spelt out, a compact wheel name split (q1l → q 1 l)."""
    out: list[str] = []
    for token in re.split(r"[^a-z0-9]+", base.translate(_UMLAUTS)):
        compact = _COMPACT.match(token)
        out += compact.groups() if compact else [token] if token else []
    return out


def _side(tokens: list[str]) -> str | None:
    """The wheel side (``left`` or ``right``) that one of ``tokens`` names, if any."""
    return next((s for s, words in _SIDE.items() if any(t in words for t in tokens)), None)


def _force_names(name: str) -> tuple[str, str | None, str | None] | None:
    """(the force letter, the side, the unit's kind) of a name like ``Y_li [kN]`` or ``Q1L``, else None."""
    base, unit = split_name(name)
    tokens = _tokens(base)
    if not tokens or tokens[0] not in ("p", "q", "y"):
        return None
    return tokens[0], _side(tokens[1:]), UNIT_KINDS.get(unit or "")


def en14363_names(names: list[str], units: dict[str, str | None] | None = None) -> bool:
    """Whether a file names its wheel forces as EN 14363 does: Q the vertical, Y the lateral.

    So it does when it has a Q and a Y column of a wheel side, Y not in a unit of length or
    angle (that is a displacement), and no P column of a side.
    """
    units = units or {}
    seen = set()
    for name in names:
        hit = _force_names(name)
        if hit is None or hit[1] is None:
            continue
        letter, _, kind = hit
        kind = UNIT_KINDS.get(units.get(name) or "") or kind
        if letter == "y" and kind in ("length", "angle"):
            continue
        seen.add(letter)
    return {"q", "y"} <= seen and "p" not in seen


def match_signal(name: str, *, taken: set[str] = frozenset(), unit: str | None = None,
                 en14363: bool = False) -> tuple[str, str | None, bool] | None:
    """The canonical signal a column name most likely holds: (signal, unit from the name, sure).

    ``sure`` is True only when the name is the signal's own (``P_left_kN``, ``roll_deg``).
    ``unit`` is the unit the file declares for the column (in :data:`UNITS`' spelling), if
    any: a signal of another kind than the unit's (or than the unit in the name) is never
    matched. ``en14363`` reads the force letters as EN 14363 does (:func:`en14363_names`).
    A quotient of forces (``Y/Q``) is no signal.
    """
    if _QUOTIENT.search(name.lower()):
        return None
    base, unit_from_name = split_name(name)
    kind = UNIT_KINDS.get(unit or unit_from_name or "")
    exact = _BY_LOWER.get(base.replace(" ", "_"))
    if (exact is not None and exact not in taken and kind in (None, SIGNALS[exact].kind)
            and not (en14363 and exact[0] in "PQ")):
        return exact, unit_from_name, True
    tokens = _tokens(base)
    joined = "_".join(tokens)
    side = _side(tokens[1:] or tokens)
    for signal, words in _WORDS_EN14363 if en14363 else _WORDS:
        if not (joined in words or any(t in words for t in tokens) or any(w in joined for w in words if len(w) > 3)):
            continue
        if signal in ("P", "Q", "dz_sec", "dz_pri"):
            if side is None:
                continue
            signal = f"{signal}_{side}"
        if signal in SIGNALS and signal not in taken and kind in (None, SIGNALS[signal].kind):
            return signal, unit_from_name, False
    return None


# --- text exports -------------------------------------------------------------------------

