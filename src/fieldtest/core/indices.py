"""Safety indices of the instrumented wheelset and the suspension kinematics of Eqs. (7)-(12).

Everything here works in the leeward-positive frame: :func:`leeward_frame` turns the
vehicle-frame signals (positive toward the right, docs/run-toml.md) into it first.
"""

from __future__ import annotations

import numpy as np

#: Signals whose sign flips when the leeward side is the left (lateral quantities and roll).
_LATERAL = ("roll_deg", "lateral_m", "yaw_deg", "ay_bogie_mps2", "ay_wheelset_mps2", "dy_sec_m", "dy_pri_m",
            "Q_left_N", "Q_right_N")


def leeward_frame(columns: dict[str, np.ndarray], leeward_side: str) -> dict[str, np.ndarray]:
    """Rename left/right to leeward/windward and make lateral quantities leeward-positive.

    ``P_left_N``/``P_right_N`` become ``P_lee_N``/``P_wind_N`` (and likewise Q and the
    vertical deflections). When ``leeward_side`` is ``"left"``, roll, lateral, yaw,
    accelerations, lateral deflections and Q change sign. Other columns pass through.
    """
    if leeward_side not in ("left", "right"):
        raise ValueError(f"leeward_side {leeward_side!r} is not 'left' or 'right'")
    flip = leeward_side == "left"
    lee, wind = ("left", "right") if flip else ("right", "left")
    out = {}
    for name, values in columns.items():
        v = -np.asarray(values) if flip and name in _LATERAL else np.asarray(values)
        for side, role in ((lee, "lee"), (wind, "wind")):
            token = f"_{side}_"
            if token in f"{name}_":
                name = name.replace(f"_{side}", f"_{role}", 1)
                break
        out[name] = v
    return out


def overturning(P_lee: np.ndarray, P_wind: np.ndarray, *, min_load_fraction: float = 0.05,
                reference_load: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Overturning coefficient ``D = (P_L − P_W)/(P_L + P_W)`` (Eq. 1), signed, leeward positive.

    Where ``P_L + P_W`` falls below ``min_load_fraction`` of ``reference_load`` (default: the
    median of ``P_L + P_W``) the quotient is meaningless: D is NaN there and the returned mask
    is False.

    Returns
    -------
    D, ok
        D, and a boolean mask of samples where it is defined.
    """
    total = np.asarray(P_lee, dtype=float) + np.asarray(P_wind, dtype=float)
    ref = float(np.nanmedian(total)) if reference_load is None else float(reference_load)
    ok = np.isfinite(total) & (total > min_load_fraction * abs(ref)) & (ref > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        D = np.where(ok, (P_lee - P_wind) / total, np.nan)
    return D, ok


def overturning_static(P_lee: np.ndarray, P_wind: np.ndarray, *, static_load: float) -> np.ndarray:
    """The variant over the static wheelset load: ``(P_L − P_W)/P_st``."""
    if not static_load > 0:
        raise ValueError(f"static_load ({static_load}) must be positive")
    return (np.asarray(P_lee, dtype=float) - np.asarray(P_wind, dtype=float)) / static_load


def derailment(Q: np.ndarray, P: np.ndarray, *, min_load: float) -> np.ndarray:
    """Derailment coefficient ``Q/P`` of one wheel (Eq. 30); NaN where ``P`` < ``min_load``."""
    P = np.asarray(P, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(P >= min_load, np.asarray(Q, dtype=float) / P, np.nan)


def unloading(P_lee: np.ndarray, P_wind: np.ndarray) -> np.ndarray:
    """Wheel unloading rate of the windward wheel, ``(P_mean − P_W)/P_mean``, ``P_mean = (P_L + P_W)/2``.

    Algebraically this equals D; it is kept as its own index because limits and reports name it.
    """
    mean = (np.asarray(P_lee, dtype=float) + np.asarray(P_wind, dtype=float)) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mean > 0, (mean - P_wind) / mean, np.nan)


def posture_from_deflections(dz_sec_lee_m, dz_sec_wind_m, dz_pri_lee_m, dz_pri_wind_m, dy_sec_m, dy_pri_m,
                             *, b_S_m: float, b_P_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Car-body roll and lateral relative to the track from suspension deflections (Eqs. 7-12).

    ``θ_B = (Δl_SW − Δl_SL)/(2 b_S)``, ``θ_Ws = (Δl_PW − Δl_PL)/(2 b_P)``, ``θ_C = θ_B + θ_Ws``;
    ``y_C = Δy_S + Δy_P``. Δl is the change in spring length, positive when it extends.

    Returns
    -------
    roll_deg, lateral_m
    """
    theta_B = (np.asarray(dz_sec_wind_m) - np.asarray(dz_sec_lee_m)) / (2 * b_S_m)
    theta_Ws = (np.asarray(dz_pri_wind_m) - np.asarray(dz_pri_lee_m)) / (2 * b_P_m)
    return np.rad2deg(theta_B + theta_Ws), np.asarray(dy_sec_m) + np.asarray(dy_pri_m)
