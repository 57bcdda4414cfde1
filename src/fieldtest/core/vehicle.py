"""The vehicle parameters that the analytic coefficients and the simulator need.

Conventions follow docs/model.md: primary stiffness and damping are per axle box, secondary per
side (air spring), b_P and b_S are the semi-spacings of the primary and secondary springs,
b is half the distance between the wheel–rail contact points and r the rolling radius.
Heights are above the top of rail. Everything is SI.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

G0 = 9.80665  # m/s², standard gravity


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Masses(_Section):
    carbody_kg: float = Field(gt=0, description="whole car-body; the half-vehicle takes half")
    carbody_roll_inertia_kgm2: float = Field(gt=0, description="whole car-body, about its centre of gravity")
    bogie_kg: float = Field(gt=0)
    bogie_roll_inertia_kgm2: float = Field(gt=0)
    wheelset_kg: float = Field(gt=0)


class Geometry(_Section):
    carbody_cg_height_m: float = Field(gt=0)
    secondary_height_m: float = Field(gt=0, description="height of the secondary lateral force (air spring)")
    bogie_cg_height_m: float = Field(gt=0)
    rolling_radius_m: float = Field(gt=0, description="r; the primary suspension acts at axle height r")
    contact_half_distance_m: float = Field(gt=0, description="b")
    primary_semi_spacing_m: float = Field(gt=0, description="b_P")
    secondary_semi_spacing_m: float = Field(gt=0, description="b_S")


class Suspension(_Section):
    vertical_stiffness_N_per_m: float = Field(gt=0)
    lateral_stiffness_N_per_m: float = Field(gt=0)
    vertical_damping_Ns_per_m: float = Field(0.0, ge=0)
    lateral_damping_Ns_per_m: float = Field(0.0, ge=0)
    anti_roll_bar_Nm_per_rad: float = Field(0.0, ge=0, description="secondary only")


class WheelRail(_Section):
    lateral_stiffness_N_per_m: float = Field(gt=0, description="gravitational and flange stiffness, per wheelset")
    creep_coefficient_N: float = Field(gt=0, description="lateral creep coefficient f22 per wheel; damping 2·f22/v")


class Aero(_Section):
    reference_area_m2: float = Field(gt=0)
    reference_length_m: float = Field(gt=0)
    air_density_kg_m3: float = Field(1.225, gt=0)
    # Polynomial coefficients in the yaw angle β in radians, lowest order first. C_Mx is the
    # rolling moment about the car-body centre of gravity, positive toward leeward.
    C_Fy: list[float] = Field(min_length=1)
    C_Fz: list[float] = Field(min_length=1)
    C_Mx: list[float] = Field(min_length=1)


class Vehicle(_Section):
    """A vehicle file (docs/vehicles.md; the shipped ones are in ``fieldtest/data/vehicles``)."""

    name: str
    source: str = ""
    masses: Masses
    geometry: Geometry
    primary: Suspension
    secondary: Suspension
    wheel_rail: WheelRail
    aero: Aero
    static_wheelset_load_N: float | None = Field(
        None, gt=0,
        description="P_st for the analytic coefficients; by default the load the masses put on a wheelset",
    )

    @property
    def mass_wheelset_load_N(self) -> float:
        """Static load on one wheelset from the masses: a quarter car-body, half a bogie, the wheelset."""
        m = self.masses
        return (m.carbody_kg / 4 + m.bogie_kg / 2 + m.wheelset_kg) * G0

    @property
    def P_st_N(self) -> float:
        """P_st used by the analytic coefficients."""
        return self.static_wheelset_load_N or self.mass_wheelset_load_N


def polyval(coeffs: list[float], x):
    """Evaluate a polynomial given lowest order first (works on floats and arrays)."""
    out = 0.0 * x
    for c in reversed(coeffs):
        out = out * x + c
    return out


DEG = math.pi / 180.0
