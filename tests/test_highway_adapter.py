"""highway-env: our drivers drive lane-keeping-v0's BicycleVehicle; our 2-DOF model against
highway-env's bicycle model with matched parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("highway_env")

from highway_env.vehicle.dynamics import BicycleVehicle

from fatigue_sim import DriverParams, PreviewFollowerDriver
from fatigue_sim.drivers import PIDLaneKeeper, PurePursuitDriver
from fatigue_sim.envs.highway import HighwayLaneKeeping, highway_vehicle_params
from fatigue_sim.vehicle import integrate

VEH = highway_vehicle_params()


def _drive(env, driver, seed=0):
    obs, info = env.reset(seed=seed)
    driver.bind(env, vehicle=info["vehicle"])
    driver.reset(seed=seed)
    base = env.unwrapped
    rec = []
    while True:
        obs, r, term, trunc, info = env.step(driver.act(obs))
        veh = base.vehicle
        lat_own = veh.lane.local_coordinates(veh.position)[1]  # highway-env's closest lane
        rec.append((info["t"], info["on_road"], lat_own, info["y"], r))
        assert env.observation_space.contains(obs)
        if term or trunc:
            break
    return np.array(rec, dtype=float)


@pytest.mark.parametrize("make", [
    lambda: PreviewFollowerDriver(DriverParams(Tp=1.2, Th=0.1, td=0.2), vehicle=VEH),
    lambda: PurePursuitDriver(vehicle=VEH),
    # the PID's default derivative gain is for 100-Hz decisions; at 10 Hz it limit-cycles
    lambda: PIDLaneKeeper(kd=0.3, vehicle=VEH),
])
def test_our_drivers_keep_the_highway_env_car_in_lane(make):
    env = HighwayLaneKeeping()
    rec = _drive(env, make())
    t, on_road, lat_own, y, _r = rec.T
    assert len(t) == 200  # lane-keeping-v0's time limit (20 s at 10 Hz), never off the road
    assert on_road.all()
    assert np.abs(y[0]) > 3.0  # the episode starts 4 m right of the lane centre
    late = t > 8.0
    assert np.abs(lat_own[late]).max() < 0.4 and np.abs(y[late]).max() < 0.4
    assert np.sqrt(np.mean(lat_own[late] ** 2)) < 0.2


def test_adapter_maps_actions_and_checks_input():
    env = HighwayLaneKeeping()
    obs, _info = env.reset(seed=0)
    assert obs.shape == (68,) and env.layout.dt == pytest.approx(0.1)
    assert env.layout.max_steering == pytest.approx(math.pi / 3)
    obs, *_ = env.step(np.array([0.25]))
    assert env.unwrapped.vehicle.action["steering"] == pytest.approx(0.25 * math.pi / 3)
    assert obs[6] == pytest.approx(0.25 * math.pi / 3)  # previous steering, wheel = road wheel
    obs, *_ = env.step(np.array([3.0]))
    assert env.unwrapped.vehicle.action["steering"] == pytest.approx(math.pi / 3)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan]))


def _highway_run(delta, u, dt):
    bv = BicycleVehicle(None, [0.0, 0.0], heading=0.0, speed=u)
    out = [[0.0, 0.0, 0.0, 0.0, 0.0]]
    for d in delta:
        bv.act({"steering": float(d), "acceleration": 0.0})
        bv.step(dt)
        out.append([bv.position[0], bv.position[1], bv.heading, bv.lateral_speed, bv.yaw_rate])
    return np.array(out)


def _ours(delta, u, dt):
    res = integrate(VEH, delta, u, dt=dt)
    return np.stack([res.X, res.Y, res.psi, res.v, res.r], axis=1)


def _rel(a, b):
    return np.abs(a - b).max(axis=0) / np.abs(b).max(axis=0)


@pytest.mark.parametrize("u", [8.3, 25.0])
def test_two_dof_matches_highway_bicycle_for_small_steering(u):
    dt = 0.01
    t = np.arange(1000) * dt
    delta = 0.01 * np.sin(2 * np.pi * 0.5 * t)  # road-wheel angle [rad]
    rel = _rel(_highway_run(delta, u, dt), _ours(delta, u, dt))
    assert rel[1:].max() < 2e-4, rel  # Y, psi, v, r: only highway-env's arctan slip differs
    # its nonlinearity grows with the slip angles (~amplitude²): 0.1 rad gives ~100x more
    big = _rel(_highway_run(10 * delta, u, dt), _ours(10 * delta, u, dt))
    assert big[4] > 30 * rel[4]


def test_highway_rk4_at_its_10_hz_step_is_inaccurate_ours_is_exact():
    u = 8.3
    t = np.arange(100) * 0.1
    delta = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    fine = np.repeat(delta, 100)
    ref = _highway_run(fine, u, 0.001)[::100]  # highway-env's own model, converged
    coarse = _highway_run(delta, u, 0.1)
    ours = _ours(delta, u, 0.1)
    assert _rel(coarse, ref)[4] > 0.03  # RK4 with dt*|lambda| = 1.9 misses the yaw rate
    assert _rel(ours, ref)[4] < 1e-3  # exact discretisation of the held input


def test_lpv_model_of_highway_env_against_ours():
    bv = BicycleVehicle(None, [0.0, 0.0], heading=0.0, speed=8.3)
    A_hw, B_hw = bv.lateral_lpv_dynamics()
    A, B, _, _ = VEH.state_space_matrices(8.3)
    np.testing.assert_allclose(A_hw, A, rtol=1e-12, atol=1e-12)
    assert B_hw[0, 0] == pytest.approx(B[0, 0])
    # highway-env 1.12's LPV input matrix has C_f a / I_z where its own simulated dynamics (and
    # ours) have 2 C_f a / I_z (docs/design-notes.md); accept the fixed version too
    assert B_hw[1, 0] == pytest.approx(B[1, 0] / 2) or B_hw[1, 0] == pytest.approx(B[1, 0])
