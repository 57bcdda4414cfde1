"""Coefficients of D = C·θ_C + E·y_C + H·a_yB + I·a_yWs + j from the vehicle's parameters (Eqs. 17-25).

Two independent routes give the same numbers, and a test holds them to it:

* :func:`closed_form`: the algebra of docs/model.md, with A and B derived from the bogie frame's
  lateral and roll equilibrium;
* :func:`static_solve`: the same four equilibrium and kinematic equations assembled as a
  matrix and solved numerically for unit posture inputs, then put through Eq. (18).

The bogie frame's equilibrium, quasi-static, per bogie (relative coordinates: θ_B, y_B of the
car-body on the bogie at the secondary, θ_Ws, y_Ws of the bogie on its wheelsets):

* lateral: ``2 K_St y_B − 4 K_Pt y_Ws = −m_B a_yB``;
* roll about its centre of gravity:
  ``4 K_Pv b_P² θ_Ws = (2 K_Sv b_S² + K_arb) θ_B + [2 K_St (h_S − h_B) + W_C] y_B + 4 K_Pt (h_B − r) y_Ws``,
  with K_arb the anti-roll bar's roll stiffness (it acts beside the secondary springs),
  where the secondary lateral force acts h_S − h_B above the bogie's centre, the primary
  lateral force h_B − r below it, and W_C = m_C g / 2 is the car-body weight on this bogie,
  whose seat the secondary's lateral deflection y_B shifts (the gravity term);
* kinematics (Eqs. 11-12): ``θ_C = θ_B + θ_Ws``, ``y_C = y_B + y_Ws``.

Accelerations follow the sign convention of the paper's Eq. (18), where the inertia terms
enter with a plus sign (``+ a_yWs·m_Ws·r/(b·P_st)``), so I = m_Ws·r/(b·P_st) > 0. A wheelset
accelerating toward leeward in fieldtest's leeward-positive frame in fact unloads the
leeward wheel (docs/model.md), so coefficients fitted to measured accelerations come out
with the opposite sign of the analytic H and I.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fieldtest.core.vehicle import G0, Vehicle

PER_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Analytic:
    C_per_deg: float
    E_per_m: float
    H_per_ms2: float
    I_per_ms2: float
    P_st_N: float
    A: float
    B: float

    def to_dict(self) -> dict:
        return {"C_per_deg": self.C_per_deg, "E_per_m": self.E_per_m, "H_per_ms2": self.H_per_ms2,
                "I_per_ms2": self.I_per_ms2, "P_st_N": self.P_st_N, "A_N": self.A, "B_kg_m": self.B}


def _terms(v: Vehicle):
    g, p, s, m = v.geometry, v.primary, v.secondary, v.masses
    return {
        "KPv": p.vertical_stiffness_N_per_m, "KPt": p.lateral_stiffness_N_per_m,
        "KSv": s.vertical_stiffness_N_per_m, "KSt": s.lateral_stiffness_N_per_m,
        "bP": g.primary_semi_spacing_m, "bS": g.secondary_semi_spacing_m, "b": g.contact_half_distance_m,
        "r": g.rolling_radius_m, "hS": g.secondary_height_m, "hB": g.bogie_cg_height_m,
        "mB": m.bogie_kg, "mWs": m.wheelset_kg, "WC": m.carbody_kg / 2 * G0, "P": v.P_st_N,
        "Karb": s.anti_roll_bar_Nm_per_rad,
    }


def closed_form(vehicle: Vehicle) -> Analytic:
    """C, E, H and I in closed form (docs/model.md, Eqs. 17-25)."""
    t = _terms(vehicle)
    KPv, KPt, KSv, KSt = t["KPv"], t["KPt"], t["KSv"], t["KSt"]
    bP, bS, b, r, P = t["bP"], t["bS"], t["b"], t["r"], t["P"]
    # the secondary's roll stiffness per bogie is 2·K_Sv·b_S² plus the anti-roll bar's, in series
    # with the primary's 4·K_Pv·b_P²; ks is half of it, as the paper's per-side terms have it
    kp, ks = KPv * bP**2, KSv * bS**2 + t["Karb"] / 2
    C_rad = 2 * kp * ks / ((2 * kp + ks) * b * P)
    G1 = 2 * KSt * (t["hS"] - t["hB"]) + t["WC"]  # moment on the bogie per metre of y_B
    G2 = 4 * KPt * (t["hB"] - r)  # moment on the bogie per metre of y_Ws
    S = 4 * KPt + 2 * KSt
    A = (G1 * 4 * KPt + G2 * 2 * KSt) / S
    B = t["mB"] * (G2 - G1) / S
    E = A * kp / ((2 * kp + ks) * b * P) + 2 * KSt * KPt * r / ((2 * KPt + KSt) * b * P)
    H = B * kp / ((2 * kp + ks) * b * P) + 2 * KPt * r * t["mB"] / (S * b * P)
    I = t["mWs"] * r / (b * P)  # noqa: E741
    return Analytic(C_rad * PER_DEG, E, H, I, P, A, B)


def static_solve(vehicle: Vehicle) -> Analytic:
    """The same coefficients by solving the bogie's static equilibrium numerically."""
    t = _terms(vehicle)
    KPv, KPt, KSv, KSt = t["KPv"], t["KPt"], t["KSv"], t["KSt"]
    # unknowns x = [θ_Ws, θ_B, y_Ws, y_B]; inputs u = [θ_C, y_C, a_yB]
    M = np.array([
        [1.0, 1.0, 0.0, 0.0],  # θ_B + θ_Ws = θ_C
        [0.0, 0.0, 1.0, 1.0],  # y_B + y_Ws = y_C
        [0.0, 0.0, -4 * KPt, 2 * KSt],  # bogie lateral
        [4 * KPv * t["bP"] ** 2, -(2 * KSv * t["bS"] ** 2 + t["Karb"]), -4 * KPt * (t["hB"] - t["r"]),
         -(2 * KSt * (t["hS"] - t["hB"]) + t["WC"])],  # bogie roll
    ])
    U = np.array([
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, -t["mB"]],
        [0.0, 0.0, 0.0],
    ])
    X = np.linalg.solve(M, U)  # response of [θ_Ws, θ_B, y_Ws, y_B] to unit θ_C, y_C, a_yB
    bP_ = t["b"] * t["P"]
    d_theta_ws = 2 * KPv * t["bP"] ** 2 / bP_  # Eq. (18)
    d_y_ws = 2 * KPt * t["r"] / bP_
    coeff = d_theta_ws * X[0] + d_y_ws * X[2]
    I = t["mWs"] * t["r"] / bP_  # noqa: E741
    # θ_Ws = θ_C·(…) + (A·y_C + B·a_yB) / (4 K_Pv b_P² + 2 K_Sv b_S²): read A and B off the solution
    roll_stiffness = 4 * KPv * t["bP"] ** 2 + 2 * KSv * t["bS"] ** 2 + t["Karb"]
    A, B = X[0, 1] * roll_stiffness, X[0, 2] * roll_stiffness
    return Analytic(float(coeff[0]) * PER_DEG, float(coeff[1]), float(coeff[2]), I, t["P"], float(A), float(B))
