"""The simulator: modes from eigenvalues, statics against closed form, determinism, plausibility."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fieldtest.core.vehicle import G0
from fieldtest.io.vehicles import DEFAULT_DIR, load_vehicle
from fieldtest.runner.simulate import load_campaign, simulate_to
from fieldtest.sim.dynamics import HalfVehicle
from fieldtest.sim.scenario import Scenario, simulate_run
from fieldtest.sim.wind import Gusts, aero_loads, case

FS = 260.0


@pytest.fixture(scope="module", params=["crh380a", "manchester-benchmark"])
def vehicle(request):
    return load_vehicle(DEFAULT_DIR / f"{request.param}.toml")


def test_free_motion_follows_the_eigenvalues(vehicle):
    hv = HalfVehicle.build(vehicle, speed_mps=250 / 3.6)
    A, _ = hv.state_space()
    lam, vec = np.linalg.eig(A)
    i = int(np.argmin(np.where(lam.imag > 0, abs(lam), np.inf)))  # the lowest oscillating mode
    t = np.arange(int(6 * FS)) / FS
    x, _ = hv.simulate(np.zeros((t.size, 4)), sfreq_hz=FS, x0=vec[:, i].real)
    exact = (vec[:, i][None, :] * np.exp(lam[i] * t)[:, None]).real
    np.testing.assert_allclose(x, exact, atol=1e-9 * np.abs(vec[:, i]).max())
    # and the reported mode is that eigenvalue
    low = hv.modes()[0]
    assert low.freq_hz == pytest.approx(abs(lam[i]) / (2 * np.pi), rel=1e-12)
    assert low.damped_freq_hz == pytest.approx(lam[i].imag / (2 * np.pi), rel=1e-12)
    # zero crossings of the dominant coordinate give the damped frequency
    k = int(np.argmax(np.abs(vec[:, i])))
    crossings = np.flatnonzero(np.diff(np.sign(x[:, k])) != 0)
    period = 2 * np.mean(np.diff(crossings)) / FS
    assert 1 / period == pytest.approx(low.damped_freq_hz, rel=0.01)


def test_undamped_modes_match_the_generalised_eigenproblem(vehicle):
    hv = HalfVehicle.build(vehicle, speed_mps=250 / 3.6)
    import scipy.linalg

    w2 = np.sort(scipy.linalg.eigvals(hv.K, hv.M).real)
    assert np.all(w2 > 0), "the model must be statically stable"
    lowest = np.sqrt(w2[0]) / (2 * np.pi)
    assert 0.3 < lowest < 1.5  # car-body sway lies below ~1 Hz (METHOD.md)


def test_static_response_against_closed_form(vehicle):
    hv = HalfVehicle.build(vehicle, speed_mps=250 / 3.6)
    F_y = 12_000.0
    t = np.arange(int(20 * FS)) / FS
    u = np.zeros((t.size, 4))
    u[:, 0] = F_y * np.clip(t / 2.0, 0, 1)  # ramp on, then hold: the motion settles
    x, xdot = hv.simulate(u, sfreq_hz=FS)
    q = x[-1, :5]
    np.testing.assert_allclose(q, hv.static_response(u[-1]), rtol=1e-6, atol=1e-12)
    q = hv.static_response(u[-1])
    s, p, wr, g = vehicle.secondary, vehicle.primary, vehicle.wheel_rail, vehicle.geometry
    # lateral force flows through each stage unchanged: deflection = force / stiffness
    assert q[4] == pytest.approx(F_y / (2 * wr.lateral_stiffness_N_per_m), rel=1e-9)
    delta_p = q[2] + (g.rolling_radius_m - g.bogie_cg_height_m) * q[3] - q[4]
    assert delta_p == pytest.approx(F_y / (4 * p.lateral_stiffness_N_per_m), rel=1e-9)
    delta_s = q[0] + (g.secondary_height_m - g.carbody_cg_height_m) * q[1] - q[2] \
        - (g.secondary_height_m - g.bogie_cg_height_m) * q[3]
    assert delta_s == pytest.approx(F_y / (2 * s.lateral_stiffness_N_per_m), rel=1e-9)


def test_wheel_loads_balance_the_overturning_moment(vehicle):
    """Roll equilibrium of the whole half-vehicle about the track centre at rail level."""
    hv = HalfVehicle.build(vehicle, speed_mps=250 / 3.6)
    F_y, M_x = 15_000.0, 4_000.0
    q = hv.static_response(np.array([F_y, M_x, 0.0, 0.0]))
    x = np.concatenate([q, np.zeros(5)])[None, :]
    f = hv.wheel_forces(x, np.zeros_like(x), np.zeros(1))
    m, g = vehicle.masses, vehicle.geometry
    W_c, W_b = m.carbody_kg / 2 * G0, m.bogie_kg * G0
    moment = F_y * g.carbody_cg_height_m + M_x + W_c * (q[0] - q[4]) + W_b * (q[2] - q[4])
    two_wheelsets = 2 * (f["P_lee"][0] - f["P_wind"][0]) * g.contact_half_distance_m
    assert two_wheelsets == pytest.approx(moment, rel=1e-9)
    assert f["P_lee"][0] + f["P_wind"][0] == pytest.approx(vehicle.mass_wheelset_load_N, rel=1e-12)


def test_gust_profile_shape():
    g = Gusts(mean_ms=15.0, peaks_ms=(30.0, -25.0), ramp_s=0.3, hold_s=0.3, interval_s=10.0, first_s=10.0,
              ramp_mean_s=0.0)
    t = np.array([5.0, 10.15, 10.45, 11.5, 20.45, 25.0])
    np.testing.assert_allclose(g.speed(t), [15.0, 22.5, 30.0, 15.0, -25.0, 15.0])


def test_aero_loads_follow_eqs_26_to_29(vehicle):
    out = aero_loads(np.array([30.0, -30.0, 0.0]), train_speed_mps=69.4, aero=vehicle.aero, wind_angle_deg=0.0)
    beta = np.arctan(30.0 / 69.4)
    assert out["beta_rad"][0] == pytest.approx(beta)
    assert out["v_res_ms"][0] == pytest.approx(np.hypot(69.4, 30.0))
    assert out["F_y"][1] == pytest.approx(-out["F_y"][0])  # odd in β: a reversed wind pushes the other way
    assert out["F_y"][2] == 0.0


@pytest.mark.parametrize("which", ["A", "B"])
def test_table1_cases_on_the_paper_vehicle_are_plausible(which):
    vehicle = load_vehicle(DEFAULT_DIR / "crh2-paper.toml")
    run = simulate_run(vehicle, Scenario(case=which, duration_s=40.0, vehicle="crh2-paper"))
    assert 0.3 < run.truth["D_max"] < 1.0
    roll_mode = next(m for m in run.truth["modes"] if "roll" in m["name"])
    assert 0.3 < roll_mode["freq_hz"] < 1.0
    if which == "B":
        assert min(p["D"] for p in run.truth["peaks"]) < -0.3  # the reversed gust drives D negative


def test_same_seed_same_bytes(tmp_path, hashes):
    scn = Scenario(run_id="R1", case="field", duration_s=20.0, seed=7, deflections=True,
                   artefacts={"pulse": True, "gaps": 2, "spikes": 2})
    for fmt in ("csv", "mdf4"):
        simulate_to(scn, tmp_path / f"a{fmt}", fmt=fmt)
        simulate_to(scn, tmp_path / f"b{fmt}", fmt=fmt)
        assert hashes(tmp_path / f"a{fmt}") == hashes(tmp_path / f"b{fmt}")
    simulate_to(scn.model_copy(update={"seed": 8}), tmp_path / "c", fmt="csv")
    assert hashes(tmp_path / "c") != hashes(tmp_path / "acsv")


def test_leeward_left_mirrors_the_vehicle_frame():
    vehicle = load_vehicle(DEFAULT_DIR / "crh380a.toml")
    right = simulate_run(vehicle, Scenario(case="A", duration_s=20.0, leeward_side="right"))
    left = simulate_run(vehicle, Scenario(case="A", duration_s=20.0, leeward_side="left"))
    np.testing.assert_allclose(left.wheelset["P_left"], right.wheelset["P_right"])
    np.testing.assert_allclose(left.posture["roll"], -right.posture["roll"])
    assert np.mean(right.posture["lateral"]) > 0 > np.mean(left.posture["lateral"])


def test_sample_scenario_file_parses():
    runs = load_campaign(Path(__file__).parents[1] / "configs" / "scenarios" / "sample.toml")
    assert [(s.run_id, s.case, s.leeward_side, fmt) for s, fmt in runs] == [
        ("R01", "A", "right", "csv"), ("R02", "B", "left", "csv-eu"), ("R03", "field", "right", "parquet")]
    assert runs[2][0].artefacts.pulse


def test_clock_model_in_truth():
    vehicle = load_vehicle(DEFAULT_DIR / "crh380a.toml")
    run = simulate_run(vehicle, Scenario(duration_s=20.0, artefacts={"posture_offset_s": 2.5, "posture_drift_ppm": 80}))
    # posture sample k sits at t_w = offset + (1 + drift) k / fs on the wheelset clock
    t_p = run.posture_time_s
    assert t_p[0] == 0.0 and np.allclose(np.diff(t_p), 1 / FS)
    assert {k: run.truth["sync"][k] for k in ("offset_s", "drift_ppm", "start_error_s")} == {
        "offset_s": 2.5, "drift_ppm": 80.0, "start_error_s": 1.2}
    assert -0.5 < run.truth["sync"]["physical_lag_s"]["roll_deg"] < 0  # the wheel forces lead the car-body
    assert 2.5 + (1 + 80e-6) * t_p[-1] <= run.wheelset_time_s[-1]


def test_case_names():
    assert case("A").peaks_ms == (30.0, 30.0) and case("B").peaks_ms == (25.0, -25.0)
    with pytest.raises(ValueError, match="is not 'A' or 'B'"):
        case("C")


def test_a_low_limit_gets_its_critical_wind_below_the_weakest_gust_searched():
    """A limit reached by a 1 m/s gust used to end the root search in a ValueError (and the
    command in a traceback); the root now lies below it, and it is a root."""
    from fieldtest.sim.cwc import characteristic_wind_curve, peak_D

    veh = load_vehicle(DEFAULT_DIR / "crh380a.toml")
    [point] = characteristic_wind_curve(veh, np.array([350.0]), limit=0.01)
    assert 0.0 < point.critical_wind_ms < 1.0
    assert peak_D(veh, train_speed_kmh=350.0, gust_peak_ms=point.critical_wind_ms) == pytest.approx(0.01, abs=5e-4)


@pytest.mark.parametrize(("option", "says"), [
    (["--duration-s", "-5"], "duration_s: Input should be greater than or equal to 5 (got -5.0)"),
    (["--speed-kmh", "0"], "speed_kmh: Input should be greater than 0 (got 0.0)"),
])
def test_simulate_options_out_of_range_are_usage_errors_before_anything_is_written(tmp_path, option, says):
    from click.testing import CliRunner

    from fieldtest.cli.main import cli

    result = CliRunner().invoke(cli, ["simulate", str(tmp_path / "sim"), *option])
    assert result.exit_code == 2, result.output
    assert says in result.output and "Traceback" not in result.output
    assert not (tmp_path / "sim").exists()
