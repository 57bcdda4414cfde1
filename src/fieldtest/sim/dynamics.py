"""A linear lateral–roll half-vehicle under crosswind: half a car-body on one bogie with two wheelsets.

Degrees of freedom, absolute and small, in a frame where +y points to leeward:
``q = [y_c, φ_c, y_b, φ_b, y_w]``: car-body lateral and roll, bogie-frame lateral and roll,
and the lateral motion of the bogie's two wheelsets (taken together; they do not roll).
Roll is positive when the top leans to leeward; angles are in radians inside this module.

Suspension forces are linear springs and viscous dampers from the vehicle file. The
gravity terms come from the static loads the suspensions carry: the secondary carries the
half car-body weight at the car-body's spring seat, the primary carries car-body and bogie
at the bogie's axle-box seat, so a lateral offset of a seat shifts that load. The wheelsets
are held laterally by a wheel–rail spring (gravitational and flange stiffness) and the
creep damping ``2·f22/v`` per wheel, against the track's lateral irregularity.

The wheel–rail vertical forces follow from each wheelset's roll equilibrium about its
contact line, so D comes from forces, not from the regression formula under test.

The equations are integrated exactly: the state-space system is discretised with the
matrix exponential for inputs that vary linearly between samples (first-order hold).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import linalg

from fieldtest.core.vehicle import G0, Vehicle

DOF = ("y_c", "phi_c", "y_b", "phi_b", "y_w")
INPUTS = ("F_y", "M_x", "y_t", "v_t")  # aero lateral force and roll moment on the half car-body; track lateral, its rate
_MODE_NAMES = {
    "y_c": "car-body lateral (lower sway)",
    "phi_c": "car-body roll (upper sway)",
    "y_b": "bogie lateral",
    "phi_b": "bogie roll",
    "y_w": "wheelset lateral",
}


@dataclass(frozen=True)
class Mode:
    name: str
    freq_hz: float
    damped_freq_hz: float
    damping_ratio: float


@dataclass(frozen=True)
class HalfVehicle:
    """Mass, damping and stiffness matrices and the input matrix of ``M q̈ + C q̇ + K q = F u``."""

    vehicle: Vehicle
    speed_mps: float
    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    F: np.ndarray

    # --- construction ------------------------------------------------------------------

    @classmethod
    def build(cls, vehicle: Vehicle, *, speed_mps: float) -> HalfVehicle:
        """Assemble the matrices for ``vehicle`` running at ``speed_mps``."""
        if speed_mps <= 0:
            raise ValueError(f"speed_mps ({speed_mps}) must be positive")
        m, g, p, s, wr = vehicle.masses, vehicle.geometry, vehicle.primary, vehicle.secondary, vehicle.wheel_rail
        h_c, h_s, h_b, r = g.carbody_cg_height_m, g.secondary_height_m, g.bogie_cg_height_m, g.rolling_radius_m
        W_c = m.carbody_kg / 2 * G0  # weight on the secondary of this bogie
        W_cb = W_c + m.bogie_kg * G0  # weight on its primary

        # Deflections as linear maps of q: secondary lateral at height h_s, secondary roll,
        # primary lateral at axle height r, primary roll (wheelsets do not roll).
        d_sl = np.array([1.0, h_s - h_c, -1.0, -(h_s - h_b), 0.0])
        d_sr = np.array([0.0, 1.0, 0.0, -1.0, 0.0])
        d_pl = np.array([0.0, 0.0, 1.0, r - h_b, -1.0])
        d_pr = np.array([0.0, 0.0, 0.0, 1.0, 0.0])
        d_w = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
        # Each element with deflection δ = d·q and force k·δ adds k·d·dᵀ to K (virtual work).
        elements = {"sl": d_sl, "sr": d_sr, "pl": d_pl, "pr": d_pr, "w": d_w}
        k = {
            "sl": 2 * s.lateral_stiffness_N_per_m,
            "sr": 2 * s.vertical_stiffness_N_per_m * g.secondary_semi_spacing_m**2 + s.anti_roll_bar_Nm_per_rad,
            "pl": 4 * p.lateral_stiffness_N_per_m,
            "pr": 4 * p.vertical_stiffness_N_per_m * g.primary_semi_spacing_m**2,
            "w": 2 * wr.lateral_stiffness_N_per_m,
        }
        c = {
            "sl": 2 * s.lateral_damping_Ns_per_m,
            "sr": 2 * s.vertical_damping_Ns_per_m * g.secondary_semi_spacing_m**2,
            "pl": 4 * p.lateral_damping_Ns_per_m,
            "pr": 4 * p.vertical_damping_Ns_per_m * g.primary_semi_spacing_m**2,
            "w": 2 * 2 * wr.creep_coefficient_N / speed_mps,  # two wheelsets, two wheels each
        }
        K = sum(k[n] * np.outer(d, d) for n, d in elements.items())
        C = sum(c[n] * np.outer(d, d) for n, d in elements.items())
        # Gravity: a seat's lateral offset from a body's centre shifts the static load it carries.
        G = np.zeros((5, 5))
        G[1, 1] += W_c * (h_c - h_s)  # car-body: W_c up at its seat, (h_s - h_c)·φ_c off its centre
        G[3, :] += W_c * np.array([1.0, h_s - h_c, -1.0, 0.0, 0.0])  # bogie: W_c down at the car's seat
        G[3, 3] += W_cb * (h_b - r)  # bogie: W_cb up at its axle-box seat
        K = K - G

        M = np.diag([m.carbody_kg / 2, m.carbody_roll_inertia_kgm2 / 2, m.bogie_kg, m.bogie_roll_inertia_kgm2,
                     2 * m.wheelset_kg])
        F = np.zeros((5, 4))
        F[0, 0] = 1.0  # F_y at the car-body centre of gravity
        F[1, 1] = 1.0  # M_x about it
        F[4, 2] = k["w"]  # track lateral irregularity drives the wheelsets through the wheel–rail spring…
        F[4, 3] = c["w"]  # …and through creep damping
        return cls(vehicle, speed_mps, M, C, K, F)

    # --- state space -------------------------------------------------------------------

    def state_space(self) -> tuple[np.ndarray, np.ndarray]:
        """``ẋ = A x + B u`` with ``x = [q, q̇]``."""
        n = self.M.shape[0]
        Minv = np.linalg.inv(self.M)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ self.K, -Minv @ self.C]])
        B = np.vstack([np.zeros((n, self.F.shape[1])), Minv @ self.F])
        return A, B

    def modes(self) -> list[Mode]:
        """Natural frequencies and damping of the model, from the eigenvalues of A, lowest first."""
        A, _ = self.state_space()
        lam, vec = np.linalg.eig(A)
        n = self.M.shape[0]
        out = []
        for i in np.flatnonzero(lam.imag > 0):
            w = abs(lam[i])
            shape = vec[:n, i]
            energy = np.abs(shape) ** 2 * np.diag(self.M)
            name = _MODE_NAMES[DOF[int(np.argmax(energy))]]
            out.append(Mode(name, w / (2 * np.pi), lam[i].imag / (2 * np.pi), -lam[i].real / w))
        return sorted(out, key=lambda mo: mo.freq_hz)

    def static_response(self, u: np.ndarray) -> np.ndarray:
        """Static displacements ``q = K⁻¹ F u`` under constant inputs."""
        return np.linalg.solve(self.K, self.F @ np.asarray(u, dtype=float))

    def simulate(self, u: np.ndarray, *, sfreq_hz: float, x0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Integrate from ``x0``, by default the static equilibrium under ``u[0]``.

        Parameters
        ----------
        u
            Inputs, shape (n_samples, 4), sampled at ``sfreq_hz``; linear between samples.
        x0
            Initial state ``[q, q̇]``.

        Returns
        -------
        x, xdot
            State and its derivative at each sample, shape (n_samples, 10).
        """
        A, B = self.state_space()
        n, m = A.shape[0], B.shape[1]
        dt = 1.0 / sfreq_hz
        # First-order hold, exactly: expm of the augmented matrix [[A, B, 0], [0, 0, I/dt], [0, 0, 0]].
        aug = np.zeros((n + 2 * m, n + 2 * m))
        aug[:n, :n] = A * dt
        aug[:n, n : n + m] = B * dt
        aug[n : n + m, n + m :] = np.eye(m)
        E = linalg.expm(aug)
        Ad, G1, G2 = E[:n, :n], E[:n, n : n + m], E[:n, n + m :]
        Bd0, Bd1 = G1 - G2, G2  # x[k+1] = Ad x[k] + Bd0 u[k] + Bd1 u[k+1]
        u = np.asarray(u, dtype=float)
        x = np.empty((u.shape[0], n))
        x[0] = np.concatenate([self.static_response(u[0]), np.zeros(n // 2)]) if x0 is None else x0
        drive = u[:-1] @ Bd0.T + u[1:] @ Bd1.T
        AdT = Ad.T
        for k in range(u.shape[0] - 1):
            x[k + 1] = x[k] @ AdT + drive[k]
        xdot = x @ A.T + u @ B.T
        return x, xdot

    def respond(self, loads: dict[str, np.ndarray], *, sfreq_hz: float, y_t: np.ndarray | None = None,
                v_t: np.ndarray | None = None, moment_factor: np.ndarray | float = 1.0
                ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Response to whole-car-body aerodynamic loads (this bogie carries half of them).

        ``y_t``, ``v_t``: track lateral irregularity and its rate (default none);
        ``moment_factor`` scales the rolling moment. Returns the state, its derivative and the
        wheel forces of :meth:`wheel_forces`.
        """
        zero = np.zeros_like(loads["F_y"])
        u = np.column_stack([loads["F_y"] / 2, loads["M_x"] * moment_factor / 2,
                             zero if y_t is None else y_t, zero if v_t is None else v_t])
        x, xdot = self.simulate(u, sfreq_hz=sfreq_hz)
        return x, xdot, self.wheel_forces(x, xdot, loads["F_z"] / 2)

    # --- wheel–rail forces -------------------------------------------------------------

    def wheel_forces(self, x: np.ndarray, xdot: np.ndarray, F_z: np.ndarray) -> dict[str, np.ndarray]:
        """Vertical and lateral wheel–rail forces on one wheelset, from its equilibrium.

        Roll about the contact line of one wheelset:
        ``(P_lee - P_wind)·b = M_p/2 + r·F_p/2 + W_cb·δ_p/2 - r·m_w·ÿ_w``, where ``M_p`` and
        ``F_p`` are the primary roll moment and lateral force of the bogie, δ_p the primary
        lateral deflection, and the last term the wheelset's own inertia at axle height.
        Vertically ``P_lee + P_wind`` is the static wheelset load less a quarter of the lift.
        """
        veh = self.vehicle
        g, p, m = veh.geometry, veh.primary, veh.masses
        r, b = g.rolling_radius_m, g.contact_half_distance_m
        q, qd, qdd = x[:, :5], x[:, 5:], xdot[:, 5:]
        phi_b, phid_b = q[:, 3], qd[:, 3]
        delta_p = q[:, 2] + (r - g.bogie_cg_height_m) * q[:, 3] - q[:, 4]
        deltad_p = qd[:, 2] + (r - g.bogie_cg_height_m) * qd[:, 3] - qd[:, 4]
        W_cb = (m.carbody_kg / 2 + m.bogie_kg) * G0
        M_p = 4 * g.primary_semi_spacing_m**2 * (p.vertical_stiffness_N_per_m * phi_b + p.vertical_damping_Ns_per_m * phid_b)
        F_p = 4 * (p.lateral_stiffness_N_per_m * delta_p + p.lateral_damping_Ns_per_m * deltad_p)
        a_w = qdd[:, 4]
        moment = M_p / 2 + r * F_p / 2 + W_cb * delta_p / 2 - r * m.wheelset_kg * a_w
        total = W_cb / 2 + m.wheelset_kg * G0 - np.asarray(F_z) / 2 / 2
        diff = moment / b
        P_lee, P_wind = (total + diff) / 2, (total - diff) / 2
        Q_total = F_p / 2 - m.wheelset_kg * a_w  # force of the wheels on the rails, toward leeward
        return {
            "P_lee": P_lee,
            "P_wind": P_wind,
            "Q_lee": Q_total * P_lee / total,
            "Q_wind": Q_total * P_wind / total,
            "delta_p": delta_p,
        }


def overturning(forces: dict[str, np.ndarray]) -> np.ndarray:
    """D of the simulated wheelset, leeward positive."""
    return (forces["P_lee"] - forces["P_wind"]) / (forces["P_lee"] + forces["P_wind"])
