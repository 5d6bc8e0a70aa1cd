#!/usr/bin/env python
"""Train a stable-baselines3 driver (PPO or SAC) on fatigue_sim/LaneFollowing-v0.

Saves ``<out>.zip`` (the model) and ``<out>.json`` (algorithm, env arguments, VecNormalize
observation statistics), which :meth:`fatigue_sim.drivers.SB3PolicyDriver.load` reads, and
evaluates the policy on held-out seeds.

The default run (the one in the README): PPO, 8 envs, decisions at action_repeat 10 (10 Hz
steering), random paper roads (16 seeds) and the default car at the road's speed profile,
60-s episodes starting anywhere in the first 1800 m, the env's reward with offset_weight 5::

    python scripts/train_rl_driver.py --out models/ppo_lane --timesteps 2000000
    python scripts/bench_env.py --rl-model models/ppo_lane      # RL vs the paper's driver
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ENV_ID = "fatigue_sim/LaneFollowing-v0"


def env_kwargs_from(args: argparse.Namespace) -> dict[str, Any]:
    kw: dict[str, Any] = {"road": args.road, "road_seed": args.road_seed,
                          "n_road_seeds": args.n_road_seeds, "vehicle": args.vehicle,
                          "dt": args.dt, "action_repeat": args.action_repeat,
                          "duration": args.duration, "init_offset": args.init_offset,
                          "init_heading": args.init_heading,
                          "s0": [args.s0_low, args.s0_high] if args.s0_high > args.s0_low
                          else args.s0_low}
    if args.speed is not None:
        kw["speed"] = args.speed
    reward = {}
    if args.offset_weight is not None:
        reward["offset_weight"] = args.offset_weight
    if args.rate_weight is not None:
        reward["rate_weight"] = args.rate_weight
    if reward:
        kw["reward"] = reward
    return kw


def train(out: str | Path, *, algo: str = "PPO", timesteps: int = 2_000_000, n_envs: int = 8,
          seed: int = 0, env_kwargs: dict[str, Any] | None = None,
          algo_kwargs: dict[str, Any] | None = None, eval_episodes: int = 8,
          verbose: int = 0) -> dict[str, Any]:
    """Train, save ``out.zip`` + ``out.json``, evaluate; returns a summary dict."""
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    import fatigue_sim  # noqa: F401  (registers the env)
    from fatigue_sim.drivers.sb3 import SB3PolicyDriver, save_metadata
    from fatigue_sim.envs import LaneFollowingVectorEnv
    from fatigue_sim.rollout import rollout

    if algo not in ("PPO", "SAC"):
        raise ValueError(f"algo must be 'PPO' or 'SAC', got {algo!r}")
    torch.set_num_threads(1)
    kw = dict(env_kwargs or {})
    venv = make_vec_env(lambda: gym.make(ENV_ID, **kw), n_envs=n_envs, seed=seed)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    defaults: dict[str, Any]
    if algo == "PPO":
        defaults = {"n_steps": 1024, "batch_size": 256, "learning_rate": 3e-4, "gamma": 0.99,
                    "gae_lambda": 0.95, "ent_coef": 0.0, "clip_range": 0.2, "n_epochs": 10,
                    "policy_kwargs": {"net_arch": [64, 64], "log_std_init": -2.5}}
    else:
        defaults = {"learning_rate": 3e-4, "buffer_size": 200_000, "batch_size": 256,
                    "gamma": 0.99, "learning_starts": 1000,
                    "policy_kwargs": {"net_arch": [128, 128]}}
    defaults.update(algo_kwargs or {})
    model = getattr(sb3, algo)("MlpPolicy", venv, seed=seed, verbose=verbose, device="cpu",
                               **defaults)
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps)
    train_s = time.perf_counter() - t0
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    base = out.with_suffix("") if out.suffix == ".zip" else out
    model.save(base.with_suffix(".zip"))
    save_metadata(base, algo=algo, env_kwargs=kw, obs_mean=venv.obs_rms.mean,
                  obs_var=venv.obs_rms.var, clip_obs=venv.clip_obs, epsilon=venv.epsilon,
                  extra={"timesteps": timesteps, "n_envs": n_envs, "seed": seed,
                         "train_seconds": train_s, "algo_kwargs": {
                             k: v for k, v in defaults.items() if k != "policy_kwargs"}})
    summary: dict[str, Any] = {"model": str(base.with_suffix(".zip")), "train_seconds": train_s,
                               "timesteps": timesteps}
    if eval_episodes:
        drv = SB3PolicyDriver.load(base)
        ev = LaneFollowingVectorEnv(num_envs=eval_episodes, **kw)
        tr = rollout(ev, drv, seed=10_000 + seed)  # held-out seeds
        valid = tr.extras["valid"]
        y = np.where(valid, tr.y, 0.0)
        rms = np.sqrt((y * y).sum(axis=1) / valid.sum(axis=1))
        summary.update(eval_rms_y_median_m=float(np.median(rms)),
                       eval_left_road=int(tr.diverged.sum()), eval_episodes=eval_episodes,
                       eval_return_mean=float(np.mean(tr.episode_return)))
    return summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="output path (without or with .zip)")
    p.add_argument("--algo", choices=("PPO", "SAC"), default="PPO")
    p.add_argument("--timesteps", type=int, default=2_000_000, help="decisions to train on")
    p.add_argument("--n-envs", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--road", default="paper")
    p.add_argument("--road-seed", type=int, default=None)
    p.add_argument("--n-road-seeds", type=int, default=16)
    p.add_argument("--vehicle", default="default")
    p.add_argument("--speed", type=float, default=None, help="constant speed (default: profile)")
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--action-repeat", type=int, default=10)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--s0-low", type=float, default=0.0, help="start stations drawn in "
                   "[s0-low, s0-high] m, so that training sees every part of the road")
    p.add_argument("--s0-high", type=float, default=1800.0)
    p.add_argument("--init-offset", type=float, default=0.5)
    p.add_argument("--init-heading", type=float, default=0.02)
    p.add_argument("--offset-weight", type=float, default=5.0,
                   help="RewardConfig.offset_weight of the training env (env default 1)")
    p.add_argument("--rate-weight", type=float, default=None,
                   help="RewardConfig.rate_weight (env default 0.01)")
    p.add_argument("--log-std-init", type=float, default=-2.5,
                   help="initial log std of the Gaussian policy (action units: 4 rad)")
    p.add_argument("--eval-episodes", type=int, default=16)
    p.add_argument("--verbose", type=int, default=0)
    args = p.parse_args(argv)
    algo_kwargs: dict[str, Any] = {}
    if args.algo == "PPO":
        algo_kwargs["policy_kwargs"] = {"net_arch": [64, 64], "log_std_init": args.log_std_init}
    else:
        algo_kwargs["policy_kwargs"] = {"net_arch": [128, 128],
                                        "log_std_init": args.log_std_init}
    summary = train(args.out, algo=args.algo, timesteps=args.timesteps, n_envs=args.n_envs,
                    seed=args.seed, env_kwargs=env_kwargs_from(args), algo_kwargs=algo_kwargs,
                    eval_episodes=args.eval_episodes, verbose=args.verbose)
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
