"""What a fit says about the run's set-up: a posture channel's sign or unit, or the leeward side, that looks wrong.

A car body that rolls or moves towards the leeward side loads the leeward wheel, so C and E
are positive on every vehicle, as the analytic ones are. An interval wholly below zero says
that a channel's sign convention is not fieldtest's. A C or E many times from the analytic
one, or above what any car body has when there is no vehicle file, points at the channel's
unit (a roll in rad declared in deg gives 57.3 times) or at the vehicle file. A wrong
``leeward_side`` turns D, roll and lateral together: C and E stay as they are, but the
crosswind's peaks of D go negative. D's own sign the other way round (the two wheels'
columns swapped) turns C, E and the peaks together.
"""

from __future__ import annotations

import numpy as np

#: Each posture coefficient of D3: its letter, its regressor, its unit and what the car body does.
_SIGNED = {"C_per_deg": ("C", "roll", "/deg", "rolls"), "E_per_m": ("E", "lateral", "/m", "moves")}
#: How far a fitted C or E may be from the analytic one before the fit asks about units: the
#: analytic model and the absorbed lead of cross-correlation move them by tens of per cent.
ANALYTIC_FACTOR = 5.0
#: Without a vehicle file, the most any car body's C or E can be: at 1° of roll, or 10 mm of lateral
#: displacement, D would reach 1 (a wheel lifting), where car bodies roll a few degrees in strong gusts.
PHYSICAL_MAX = {"C_per_deg": (1.0, "deg", 1.0), "E_per_m": (100.0, "mm", 1e3)}  # (most, shown in, per unit)
#: Unit mix-ups that scale a posture coefficient by a known factor: (factor, what gives it).
_UNIT_SLIPS = {
    "C_per_deg": ((180 / np.pi, "a roll logged in rad but declared in deg"),
                  (np.pi / 180, "a roll logged in deg but declared in rad"),
                  (1000 * np.pi / 180, "a roll logged in mrad but declared in deg")),
    "E_per_m": ((1000.0, "a lateral logged in m but declared in mm"), (100.0, "one logged in m but declared in cm"),
                (10.0, "one logged in cm but declared in mm"), (1e-3, "one logged in mm but declared in m")),
}


def below_zero(d3: dict) -> list[str]:
    """D3's posture coefficients (``C_per_deg``, ``E_per_m``) whose interval lies wholly below zero."""
    return [key for key in _SIGNED if d3["ci95"][key][1] < 0]


def plausibility_warnings(d3: dict, peaks: list[dict], analytic: dict | None, leeward_side: str) -> list[str]:
    """Warnings for the set-up that D3's fit and the peaks of D put in doubt (none when they look right).

    ``d3`` is the fit as results.json has it, ``peaks`` the reported peaks of D (each with its
    signed ``D``), ``analytic`` the vehicle's coefficients or None.
    """
    negative = below_zero(d3)
    peaks_negative = len(peaks) >= 2 and all(p["D"] < 0 for p in peaks)
    if len(negative) == len(_SIGNED) and peaks_negative:
        return [f"D3's C ({d3['C_per_deg']:.4g} /deg) and E ({d3['E_per_m']:.4g} /m) are both below zero, and each "
                f"of the {len(peaks)} largest peaks of |D| is negative: D's sign looks the other way round, as when "
                "the two wheels' forces are swapped. Check column in [sources.wheelset.channels.P_left] and "
                "[sources.wheelset.channels.P_right]"]
    out = [_sign(d3, key, analytic) for key in negative]
    check = _scale if analytic else _bound
    out += [w for key in _SIGNED if key not in negative and (w := check(d3, key, analytic)) is not None]
    if peaks_negative:
        other = "left" if leeward_side == "right" else "right"
        out.append(f"each of the {len(peaks)} largest peaks of |D| is negative: there the {other} wheel carries more "
                   f"of the load, not the leeward one, so the crosswind seems to blow towards the {other}. Is "
                   f"leeward_side = {leeward_side!r} in run.toml right (and left and right those of the direction "
                   "of travel)?")
    return out


def _sign(d3: dict, key: str, analytic: dict | None) -> str:
    coef, signal, unit, verb = _SIGNED[key]
    lo, hi = d3["ci95"][key]
    vehicle = f"; the vehicle's analytic {coef} is {analytic[key]:+.4g} {unit}" if analytic else ""
    return (f"D3's {coef} is {d3[key]:.4g} {unit}, and its interval [{lo:.4g}, {hi:.4g}] lies below zero, where a "
            f"car body that {verb} towards the leeward side raises D ({coef} > 0 on every vehicle{vehicle}). Is "
            f"{signal}'s sign the other way round? fieldtest's {signal} is positive when the car body {verb} to the "
            f"right, looking in the direction of travel: scale = -1 in [sources.posture.channels.{signal}] turns it")


def _bound(d3: dict, key: str, analytic: None) -> str | None:
    """The warning when, without a vehicle file, D3's C or E is above what any car body has (:data:`PHYSICAL_MAX`)."""
    coef, signal, unit, _ = _SIGNED[key]
    most, shown, per = PHYSICAL_MAX[key]
    if d3[key] <= most:
        return None
    factor, slip = _UNIT_SLIPS[key][0]
    return (f"D3's {coef} is {d3[key]:.4g} {unit}: D would reach 1 (a wheel lifting) at {per / d3[key]:.3g} {shown} "
            f"of {signal}, and no car body's {coef} is above {most:g} {unit} (D = 1 at {per / most:g} {shown}). Is "
            f"{signal}'s unit right (unit in [sources.posture.channels.{signal}])? {slip[0].upper() + slip[1:]} gives "
            f"{factor:.4g} times the {coef}. A vehicle file (vehicle in run.toml) lets the fit compare it with the "
            "analytic one")


def _scale(d3: dict, key: str, analytic: dict) -> str | None:
    coef, signal, unit, _ = _SIGNED[key]
    if not (analytic[key] > 0 and d3[key] > 0):
        return None
    ratio = d3[key] / analytic[key]
    if 1 / ANALYTIC_FACTOR <= ratio <= ANALYTIC_FACTOR:
        return None
    factor, slip = min(_UNIT_SLIPS[key], key=lambda s: abs(np.log(ratio / s[0])))
    like = f", close to the {factor:.4g} times that {slip} gives" if abs(np.log(ratio / factor)) < 0.5 else ""
    return (f"D3's {coef} is {d3[key]:.4g} {unit}, {ratio:.3g} times the vehicle's analytic {analytic[key]:.4g} "
            f"{unit}{like}. Is {signal}'s unit right (unit in [sources.posture.channels.{signal}]), and is the "
            "vehicle file this vehicle's?")
