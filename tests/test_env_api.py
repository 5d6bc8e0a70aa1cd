"""Gymnasium API of fatigue_sim/LaneFollowing-v0: registration, checkers, seeding, spaces,
episode ends, actions, rendering."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import fatigue_sim
from fatigue_sim import Road
from fatigue_sim.envs import ENV_ID, INFO_KEYS, LaneFollowingEnv, LaneFollowingVectorEnv
from fatigue_sim.road import Arc, Clothoid, Straight


def _short_env(**kw):
    kw.setdefault("duration", 4.0)
    kw.setdefault("road_seed", 0)
    return gym.make(ENV_ID, **kw)


def test_registered_on_import_with_string_entry_points():
    spec = gym.spec(ENV_ID)
    assert spec.entry_point == "fatigue_sim.envs.lane_following:LaneFollowingEnv"
    assert spec.vector_entry_point == "fatigue_sim.envs.lane_following:LaneFollowingVectorEnv"
    env = gym.make(f"fatigue_sim:{ENV_ID}", road_seed=0, duration=1.0)
    assert isinstance(env.unwrapped, LaneFollowingEnv)
    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                        road_seed=0, duration=1.0)
    assert isinstance(venv, LaneFollowingVectorEnv)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    assert "fatigue_sim.envs" in fatigue_sim.__dict__["envs"].__name__


def test_gymnasium_check_env_with_render():
    from gymnasium.utils.env_checker import check_env

    env = _short_env(render_mode="rgb_array", duration=2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)  # includes the render check and seeded-determinism checks


@pytest.mark.parametrize("kw", [{}, {"action_repeat": 5, "road_seed": None, "vehicle": "random"}])
def test_sb3_check_env_without_warnings(kw):
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(_short_env(**kw), warn=True)


def test_spaces_layout_and_bounds():
    env = _short_env()
    lay = env.unwrapped.layout
    obs_space, act_space = env.observation_space, env.action_space
    assert obs_space.shape == (7 + 61,) and obs_space.dtype == np.float32
    assert np.all(np.isfinite(obs_space.low)) and np.all(np.isfinite(obs_space.high))
    assert act_space.shape == (1,) and act_space.low[0] == -1 and act_space.high[0] == 1
    assert lay.slices["preview"] == slice(7, 68) and lay.slices["speed"] == slice(5, 6)
    assert len(lay.names) == 68 and lay.names[7] == "preview[0]"
    # preview bounds grow with tau: |P(tau)| <= u_max tau (chord <= arc length)
    assert obs_space.high[8] < obs_space.high[67]
    env64 = _short_env(dtype="float64", preview=fatigue_sim.PreviewGrid(0.1, 2.0))
    assert env64.observation_space.dtype == np.float64
    assert env64.observation_space.shape == (7 + 21,)
    assert env64.action_space.dtype == np.float64


def test_seeded_resets_reproduce_bit_for_bit():
    kw = {"road_seed": None, "vehicle": "random", "speed": (12.0, 25.0), "init_offset": 0.5,
          "init_heading": 0.02, "duration": 3.0}
    a, b = _short_env(**kw), _short_env(**kw)
    rng = np.random.default_rng(5)
    acts = rng.uniform(-0.05, 0.05, (150, 1)).astype(np.float32)
    for seed in (0, 1, 123):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        assert oa.tobytes() == ob.tobytes()
        assert ia["scenario"] == ib["scenario"]
        for act in acts:
            ra = a.step(act)
            rb = b.step(act)
            assert ra[0].tobytes() == rb[0].tobytes() and ra[1:4] == rb[1:4] and ra[4] == rb[4]
            if ra[2] or ra[3]:
                break
    # different seeds choose different scenarios
    sc = {a.reset(seed=s)[1]["scenario"] for s in range(6)}
    assert len(sc) > 1
    # reset without a seed continues the generator; reseeding restores the stream
    a.reset(seed=9)
    first = a.reset()[1]["scenario"]
    a.reset(seed=9)
    assert a.reset()[1]["scenario"] == first


def test_reset_options_pick_road_vehicle_speed(tmp_path):
    road = Road.from_segments([Straight(200.0), Clothoid(40, 0, 1 / 150), Arc(100, 1 / 150),
                               Straight(300.0)])
    path = tmp_path / "road.json"
    road.to_json(path)
    env = _short_env()
    _, info = env.reset(seed=0, options={"road": str(path), "vehicle": "ratio_quick",
                                         "speed": 15.0, "y0": 0.3, "heading0": 0.01})
    sc = info["scenario"]
    assert sc.road == road and sc.vehicle.name == "ratio_quick" and sc.speed == 15.0
    assert info["u"] == 15.0 and info["y"] == pytest.approx(0.3, abs=1e-9)
    assert info["heading_error"] == pytest.approx(0.01, abs=1e-12)
    _, info = env.reset(options={"road": "large_curvature", "road_seed": 2})
    assert info["road"].name == "large_curvature(seed=2)"
    _, info = env.reset(options={"road": road.to_json()})
    assert info["road"] == road
    env2 = _short_env(s0=(100.0, 400.0), duration=1.0)
    starts = [env2.reset(seed=k)[1]["s"] for k in range(5)]
    assert all(100.0 <= x <= 400.0 for x in starts) and len(set(starts)) == 5
    with pytest.raises(ValueError, match="s0"):
        _short_env(s0=(5.0, 1.0))
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"speeed": 3})
    with pytest.raises(ValueError, match="speed"):
        env.reset(options={"speed": 60.0})
    with pytest.raises(ValueError, match="vehicle variant"):
        env.reset(options={"vehicle": "tank"})
    with pytest.raises(ValueError, match="y0"):
        env.reset(options={"y0": 9.0})


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="dt"):
        LaneFollowingEnv(dt=0.5)
    with pytest.raises(ValueError, match="dtype"):
        LaneFollowingEnv(dtype="int8")
    with pytest.raises(ValueError, match="road must be"):
        LaneFollowingEnv(road="motorway")
    with pytest.raises(ValueError, match="action_repeat"):
        LaneFollowingEnv(action_repeat=0)
    with pytest.raises(TypeError):
        LaneFollowingEnv(roads="paper")
    with pytest.raises(ValueError, match="render_mode"):
        LaneFollowingEnv(render_mode="human")


def test_nan_action_raises_and_out_of_range_is_clipped():
    env = _short_env(dtype="float64")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    a, b = _short_env(dtype="float64"), _short_env(dtype="float64")
    a.reset(seed=0)
    b.reset(seed=0)
    for big, one in ((np.array([7.5]), np.array([1.0])), (np.array([-np.inf]), np.array([-1.0]))):
        oa, *_ = a.step(big)
        ob, *_ = b.step(one)
        np.testing.assert_array_equal(oa, ob)
    assert oa[6] == -env.unwrapped.settings.max_steering  # previous steering = clipped action


def test_random_actions_never_leave_nan_or_bounds_and_episodes_end():
    env = _short_env(duration=30.0, road_seed=None, vehicle="random", action_repeat=2)
    rng = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    env.reset(seed=0)
    for _ in range(3000):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
        assert env.observation_space.contains(obs)
        assert np.isfinite(r) and all(np.isfinite(info[k]) for k in INFO_KEYS)
        if term or trunc:
            ends["terminated" if term else "truncated"] += 1
            if term:  # off the road or diverged as simulate() defines it
                assert (abs(info["y"]) > 3.5 or abs(info["yddot"]) > 15.0
                        or abs(info["heading_error"]) > math.pi / 2)
            env.reset()
    assert ends["terminated"] > 0  # full-lock steering leaves the road


def test_truncation_at_time_limit_and_at_road_end():
    env = _short_env(duration=0.5, dtype="float64")
    env.reset(seed=0)
    n = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(1))
        n += 1
        if term or trunc:
            break
    assert trunc and not term and n == 50 and info["t"] == pytest.approx(0.5)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))
    # a 300-m straight road at 20 m/s: the preview (60 m) reaches the end near s = 240 m
    road = Road.from_segments([Straight(300.0)])
    env = _short_env(road=road, speed=20.0, duration=60.0, dtype="float64")
    env.reset(seed=0)
    while True:
        _obs, _r, term, trunc, info = env.step(np.zeros(1))
        if term or trunc:
            break
    assert trunc and not term
    assert 240.0 - 0.25 <= info["s"] <= 240.0 + 0.25 and info["t"] < 12.1
    with pytest.raises(ValueError, match="too short"):
        env.reset(options={"s0": 250.0})


def test_termination_when_leaving_the_road_and_reward():
    env = _short_env(duration=20.0, dtype="float64", half_width=2.0, speed=20.0)
    _obs, info = env.reset(seed=0)
    total = 0.0
    while True:
        _, r, term, trunc, info = env.step(np.array([0.05]))  # constant left steer
        total += r
        if term or trunc:
            break
    assert term and info["y"] > 2.0
    # reward = 1 - (y/w)^2 - 0.01 (rate/1 rad/s)^2; the first step's rate is 0.05*4/0.01 rad/s
    env.reset(seed=0)
    _, r0, *_ = env.step(np.array([0.05]))
    _, r1, *_ = env.step(np.array([0.05]))
    assert r0 == pytest.approx(1 - 0.01 * (0.2 / 0.01) ** 2, abs=1e-6)
    assert 0.99 < r1 <= 1.0


def test_divergence_terminates_as_in_simulate():
    env = _short_env(dtype="float64", speed=25.0, duration=10.0)
    env.reset(seed=0)
    while True:  # full lock at 25 m/s: a_y far beyond 15 m/s² long before the road edge
        _, _, term, trunc, info = env.step(np.array([1.0]))
        if term or trunc:
            break
    assert term and abs(info["yddot"]) > 15.0 and abs(info["y"]) < 3.5
    env = _short_env(dtype="float64", speed=25.0, duration=10.0, max_lateral_accel=1e3,
                     max_heading_error=3.0)
    env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(np.array([1.0]))
        if term or trunc:
            break
    assert term and abs(info["y"]) > 3.5


def test_info_true_state_and_heading_error():
    env = _short_env(dtype="float64")
    obs, info = env.reset(seed=0, options={"heading0": 0.05})
    assert set(INFO_KEYS) <= set(info)
    assert info["psi"] == pytest.approx(0.05)  # the paper road starts along +X
    assert obs[3] == pytest.approx(0.05) and obs[5] == info["u"]
    for _ in range(10):
        obs, _, _, _, info = env.step(np.zeros(1))
    road = env.unwrapped.road
    assert math.isclose(obs[3], info["psi"] - float(road.heading(info["s"])), abs_tol=1e-12)
    assert isinstance(info["section"], int)


def test_render_rgb_array_frames():
    env = _short_env(render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(20):
        env.step(np.array([0.01], dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # something was drawn
    env.close()
    plain = LaneFollowingEnv(road_seed=0)
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert plain.render() is None
