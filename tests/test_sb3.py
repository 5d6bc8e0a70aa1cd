"""stable-baselines3: a tiny training run through scripts/train_rl_driver.py, then the saved
policy drives the env as SB3PolicyDriver (API check; the real run is in the benchmark)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from fatigue_sim import PreviewGrid
from fatigue_sim.drivers import SB3PolicyDriver
from fatigue_sim.envs import ENV_ID, LaneFollowingVectorEnv
from fatigue_sim.rollout import rollout

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "train_rl_driver.py"


def _script():
    spec = importlib.util.spec_from_file_location("train_rl_driver", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("sb3") / "ppo_tiny"
    kw = {"road": "paper", "road_seed": 0, "action_repeat": 10, "duration": 3.0,
          "init_offset": 0.3, "reward": {"offset_weight": 5.0}}
    summary = _script().train(out, algo="PPO", timesteps=128, n_envs=2, seed=0, env_kwargs=kw,
                              algo_kwargs={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
                              eval_episodes=2)
    return out, kw, summary


def test_training_saves_model_and_metadata(trained):
    out, kw, summary = trained
    assert out.with_suffix(".zip").is_file()
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["algo"] == "PPO" and meta["env_kwargs"] == kw
    assert len(meta["obs_mean"]) == 68 and min(meta["obs_var"]) >= 0.0
    assert summary["timesteps"] == 128 and summary["eval_episodes"] == 2


def test_sb3_policy_driver_drives_the_env(trained):
    out, kw, _ = trained
    drv = SB3PolicyDriver.load(out)
    assert drv.algo == "PPO" and drv.env_kwargs == kw
    env = gym.make(ENV_ID, **drv.env_kwargs)
    a = rollout(env, drv, seed=5)
    b = rollout(env, drv, seed=5)
    assert a.n_steps > 1 and np.array_equal(a.delta_sw, b.delta_sw)  # deterministic policy
    assert np.all(np.abs(a.actions) <= 1.0)
    # the policy sees the observation normalised as VecNormalize did in training
    obs, _ = env.reset(seed=5)
    x = drv.normalize(obs.astype(np.float64))
    manual = np.clip((obs - drv.obs_mean) / np.sqrt(drv.obs_var + drv.epsilon), -10, 10)
    np.testing.assert_allclose(x, manual)
    act, _ = drv.model.predict(x.astype(np.float32), deterministic=True)
    drv.bind(env)
    drv.reset()
    np.testing.assert_allclose(drv.act(obs), np.clip(act, -1, 1), rtol=1e-6)


def test_sb3_policy_driver_batches_and_checks_the_layout(trained):
    out, kw, _ = trained
    drv = SB3PolicyDriver.load(out)
    venv = LaneFollowingVectorEnv(num_envs=3, **kw)
    obs, _ = venv.reset(seed=0)
    drv.bind(venv)
    drv.reset(num_envs=3)
    batch = drv.act_batch(obs)
    assert batch.shape == (3, 1)
    single = SB3PolicyDriver.load(out).bind(venv)
    for i in range(3):
        single.reset()
        np.testing.assert_allclose(single.act(obs[i]), batch[i], rtol=1e-6, atol=1e-7)
    other = gym.make(ENV_ID, preview=PreviewGrid(0.1, 2.0))
    with pytest.raises(ValueError, match="shape"):
        drv.bind(other)
    with pytest.raises(ValueError, match="not found"):
        SB3PolicyDriver.load(out.with_name("missing"))
