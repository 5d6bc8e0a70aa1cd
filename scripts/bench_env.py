#!/usr/bin/env python
"""Throughput of fatigue_sim/LaneFollowing-v0 beside its peers, measured in one process.

Peers: Gymnasium's CartPole-v1 (``gym.make``) and ``CartPoleVectorEnv`` (1024 envs), and
highway-env's ``lane-keeping-v0`` (``gym.make``). Every env gets pre-drawn actions from its
action space (a seeded generator, drawn before the timed loop); episodes that end are reset
inside the timed loop, as a training loop would. Each measurement is repeated (peers
interleaved) and the medians are reported; numba compile time is measured separately and kept
out of the timed region.

Targets (issues 3 and 13): single env ≥ 0.5 × CartPole-v1 and ≥ 10 × lane-keeping-v0 steps/s;
native vector env with 1024 sub-envs ≥ 0.25 × CartPoleVectorEnv env-steps/s (random actions and
the paper's driver acting on every observation) and ≥ 200 × lane-keeping-v0 single-env steps/s.
Every figure is also given per CPU-second of the process (``time.process_time``), the per-core
figure that a shared host disturbs least.

With ``--rl-model PATH`` (a model saved by ``scripts/train_rl_driver.py``) it also compares the
RMS lateral offset of the RL driver with the paper's preview-follower and the classic drivers on
the same episodes.

Usage::

    python scripts/bench_env.py                      # throughput, 5 repeats
    python scripts/bench_env.py --repeats 9 --json bench_env.json
    python scripts/bench_env.py --rl-model models/ppo_lane --episodes 32
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np

import fatigue_sim  # noqa: F401  (registers fatigue_sim/LaneFollowing-v0)
from fatigue_sim.machine import cpu_model

ENV_ID = "fatigue_sim/LaneFollowing-v0"


def _actions(space: gym.Space, n: int, seed: int) -> list[Any]:
    rng = np.random.default_rng(seed)
    if isinstance(space, gym.spaces.Discrete):
        return [int(a) for a in rng.integers(0, space.n, n)]
    lo, hi = space.low, space.high
    return list(rng.uniform(lo, hi, (n, *space.shape)).astype(space.dtype))


def _vector_actions(space: gym.Space, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    if isinstance(space, gym.spaces.MultiDiscrete):
        return list(rng.integers(0, space.nvec, (n, *space.shape)))
    return list(rng.uniform(space.low, space.high, (n, *space.shape)).astype(space.dtype))


def time_single(env: gym.Env, actions: list[Any]) -> tuple[float, int, float]:
    """Steps per second over the pre-drawn actions (resets included), the episode count and
    steps per CPU-second of the process (the per-core figure)."""
    env.reset(seed=0)
    episodes = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
            episodes += 1
    cpu = time.process_time() - c0
    return len(actions) / (time.perf_counter() - t0), episodes, len(actions) / cpu


def time_vector(env: Any, actions: list[np.ndarray] | Any) -> tuple[float, float, float]:
    """Env-steps per second (num_envs x steps / s), the mean number of episode ends per step and
    env-steps per CPU-second. ``actions`` is a list of action batches, or a driver (bound to
    the env, with ``act_batch``) that acts on every observation."""
    obs, _ = env.reset(seed=0)
    driver = None if isinstance(actions, list) else actions
    if driver is not None:
        driver.reset(seed=0, num_envs=env.num_envs)
    steps = len(actions) if driver is None else STEPS_DRIVER[0]
    ends = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(steps):
        a = actions[i] if driver is None else driver.act_batch(obs)
        obs, _, term, trunc, _ = env.step(a)
        ends += int(np.count_nonzero(term | trunc))
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return env.num_envs * steps / dt, ends / steps, env.num_envs * steps / cpu


STEPS_DRIVER = [200]  # steps of the driven vector run (set from --steps-vector)


def preview_cost(venv: Any, repeats: int) -> dict[str, float]:
    """Thread-CPU nanoseconds per preview point of ``_kernels.preview_row`` as the vector env's
    kernel runs it (compiled without the numba runtime, one loop over the sub-envs, the env's
    road tables and current states), the median of ``repeats`` timings of 20 calls."""
    from numba import njit

    from fatigue_sim import _kernels as K
    from fatigue_sim.envs import _step as S

    @njit(cache=False, nogil=True, _nrt=False)
    def rows(RX, RY, RTX, RTY, RI, RF, ST, UNOW, dtau, M, out):
        for b in range(ST.shape[0]):
            K.preview_row(RX, RY, RTX, RTY, RI[b, 0], RI[b, 1], RF[b, 0], ST[b, S.S_S],
                          UNOW[b], dtau, M, ST[b, S.S_CX], ST[b, S.S_CY], ST[b, S.S_TX],
                          ST[b, S.S_TY], out, b, 7)

    core = venv.unwrapped._core
    RX, RY, RTX, RTY = core.pool.table[:4]
    grid = venv.unwrapped.settings.preview
    info = core.INFO if core.INFO.shape[0] == S.N_INFO else core.INFO.T  # (key, row); older
    unow = np.ascontiguousarray(info[S.INFO_KEYS.index("u")])  # code kept (row, key)
    out = np.zeros_like(core.OBS)
    args = (RX, RY, RTX, RTY, core.RI, core.RF, core.ST, unow, grid.dtau, grid.M, out)
    rows(*args)
    ts = []
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(20):
            rows(*args)
        ts.append((time.thread_time() - t0) / 20)
    n, pts = core.ST.shape[0], grid.M + 1
    t = statistics.median(ts)
    return {"preview_ns_per_point": t / (n * pts) * 1e9, "preview_ns_per_row": t / n * 1e9,
            "preview_points": pts}


def throughput(args: argparse.Namespace) -> dict[str, Any]:
    import highway_env  # noqa: F401  (registers lane-keeping-v0)

    out: dict[str, Any] = {"load_before": os.getloadavg()}
    t0 = time.perf_counter()
    ours = gym.make(ENV_ID)
    ours.reset(seed=0)
    ours.step(ours.action_space.sample())
    out["compile_single_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ours_vec = gym.make_vec(ENV_ID, num_envs=args.num_envs, vectorization_mode="vector_entry_point",
                            parallel=args.threads if args.threads else None)
    ours_vec.reset(seed=0)
    ours_vec.step(ours_vec.action_space.sample())
    out["compile_vector_s"] = time.perf_counter() - t0
    out["vector_threads"] = ours_vec.unwrapped.threads
    ours_serial = gym.make_vec(ENV_ID, num_envs=args.num_envs,
                               vectorization_mode="vector_entry_point", parallel=False)
    cart = gym.make("CartPole-v1")
    cart_vec = gym.make_vec("CartPole-v1", num_envs=args.num_envs,
                            vectorization_mode="vector_entry_point")
    lk = gym.make("lane-keeping-v0")
    from fatigue_sim.drivers import PreviewFollowerDriver
    from fatigue_sim.fatigue import typical_params

    ours_drv_env = gym.make_vec(ENV_ID, num_envs=args.num_envs,
                                vectorization_mode="vector_entry_point",
                                parallel=args.threads if args.threads else None)
    p0 = typical_params("none")
    paper = PreviewFollowerDriver(p0).bind(ours_drv_env.unwrapped)
    STEPS_DRIVER[0] = args.steps_vector
    singles = {
        "cartpole": (cart, _actions(cart.action_space, args.steps_single, 1)),
        "ours": (ours, _actions(ours.action_space, args.steps_single, 2)),
        "lane_keeping": (lk, _actions(lk.action_space, args.steps_highway, 3)),
    }
    vectors = {
        "cartpole_vec": (cart_vec, _vector_actions(cart_vec.action_space, args.steps_vector, 4)),
        "ours_vec": (ours_vec, _vector_actions(ours_vec.action_space, args.steps_vector, 5)),
        "ours_vec_serial": (ours_serial,
                            _vector_actions(ours_serial.action_space, args.steps_vector, 5)),
        "ours_vec_paper_driver": (ours_drv_env, paper),
    }
    for env, acts in list(singles.values()):  # warm-up outside the timed region
        time_single(env, acts[:50])
    for env, acts in list(vectors.values()):
        time_vector(env, acts[:3] if isinstance(acts, list) else acts)
    runs: dict[str, list[float]] = {k: [] for k in (*singles, *vectors)}
    extra: dict[str, list[float]] = {k: [] for k in (*singles, *vectors)}
    per_cpu: dict[str, list[float]] = {k: [] for k in (*singles, *vectors)}
    for rep in range(args.repeats):
        for name, (env, acts) in singles.items():
            rate, eps, rcpu = time_single(env, acts)
            runs[name].append(rate)
            extra[name].append(eps)
            per_cpu[name].append(rcpu)
        for name, (env, acts) in vectors.items():
            rate, ends, rcpu = time_vector(env, acts)
            runs[name].append(rate)
            extra[name].append(ends)
            per_cpu[name].append(rcpu)
        print(f"  repeat {rep + 1}/{args.repeats}: " + ", ".join(
            f"{k} {v[-1]:,.0f}" for k, v in runs.items()), flush=True)
    med = {k: statistics.median(v) for k, v in runs.items()}
    out["median_steps_per_s"] = med
    medc = {k: statistics.median(v) for k, v in per_cpu.items()}
    out["median_steps_per_cpu_s"] = medc
    out["runs"] = runs
    out["episode_ends"] = {k: statistics.median(v) for k, v in extra.items()}
    out["ratios"] = {
        "single_vs_cartpole": med["ours"] / med["cartpole"],
        "single_vs_lane_keeping": med["ours"] / med["lane_keeping"],
        "vector_vs_cartpole_vec": med["ours_vec"] / med["cartpole_vec"],
        "vector_vs_lane_keeping": med["ours_vec"] / med["lane_keeping"],
        "vector_serial_vs_cartpole_vec": med["ours_vec_serial"] / med["cartpole_vec"],
        "vector_paper_driver_vs_cartpole_vec": med["ours_vec_paper_driver"]
        / med["cartpole_vec"],
        "vector_per_cpu_vs_cartpole_vec_per_cpu": medc["ours_vec"] / medc["cartpole_vec"],
    }
    out["targets"] = {"single_vs_cartpole": 0.5, "single_vs_lane_keeping": 10.0,
                      "vector_vs_cartpole_vec": 0.25, "vector_vs_lane_keeping": 200.0,
                      "vector_paper_driver_vs_cartpole_vec": 0.25}
    out["preview"] = preview_cost(ours_vec, max(5, args.repeats))
    out["load_after"] = os.getloadavg()
    for env in (ours, cart, lk):
        env.close()
    for env in (ours_vec, ours_serial, cart_vec, ours_drv_env):
        env.close()
    return out


def rl_comparison(args: argparse.Namespace) -> dict[str, Any]:
    from fatigue_sim.drivers import (
        DriverParams,
        PIDLaneKeeper,
        PreviewFollowerDriver,
        PurePursuitDriver,
        SB3PolicyDriver,
        StanleyDriver,
    )
    from fatigue_sim.envs import LaneFollowingVectorEnv
    from fatigue_sim.fatigue import FatigueLevelDriver, typical_params
    from fatigue_sim.rollout import rollout

    rl = SB3PolicyDriver.load(args.rl_model)
    kw = dict(rl.env_kwargs)
    # the standard episode: from the start of the road, on the centreline (as simulate)
    kw.update(duration=args.duration, s0=0.0, init_offset=0.0, init_heading=0.0)
    kw.pop("reward", None)
    if kw.get("road_seed") is None and not args.training_roads:
        kw["n_road_seeds"] = None  # roads the policy has not seen (2^31 preset seeds)
    rep = int(kw.get("action_repeat", 1))
    env_rl = LaneFollowingVectorEnv(num_envs=args.episodes, **kw)
    env_100 = LaneFollowingVectorEnv(num_envs=args.episodes, **{**kw, "action_repeat": 1})
    p0 = typical_params("none")
    pf = DriverParams(p0.Tp, p0.Th, p0.td)  # the level-"none" mean driver without noise
    runs = [
        (f"RL ({rl.algo}, {100 // rep} Hz decisions)", rl, env_rl),
        (f"paper preview-follower, 100 Hz (Tp {pf.Tp:.2f}, Th {pf.Th:.2f}, td {pf.td:.2f}, "
         "no noise)", PreviewFollowerDriver(pf), env_100),
        (f"paper preview-follower, {100 // rep} Hz decisions", PreviewFollowerDriver(pf), env_rl),
        ("fatigue level none (sampled, with noise), 100 Hz", FatigueLevelDriver("none"),
         env_100),
        ("fatigue level moderate (sampled, with noise), 100 Hz",
         FatigueLevelDriver("moderate"), env_100),
        ("pure pursuit, 100 Hz", PurePursuitDriver(), env_100),
        ("Stanley, 100 Hz", StanleyDriver(), env_100),
        ("PID lane keeper, 100 Hz", PIDLaneKeeper(), env_100),
    ]
    res: dict[str, Any] = {"env_kwargs": {k: repr(v) for k, v in kw.items()},
                           "episodes": args.episodes, "seed": args.seed}
    for name, drv, env in runs:
        t0 = time.perf_counter()
        tr = rollout(env, drv, seed=args.seed)
        valid = tr.extras["valid"]
        y = np.where(valid, tr.y, 0.0)
        rms = np.sqrt((y * y).sum(axis=1) / valid.sum(axis=1))
        res[name] = {"rms_y_median_m": float(np.median(rms)), "rms_y_mean_m": float(rms.mean()),
                     "rms_y_max_m": float(rms.max()), "left_road": int(tr.diverged.sum()),
                     "seconds": time.perf_counter() - t0}
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--steps-single", type=int, default=20000)
    p.add_argument("--steps-highway", type=int, default=2000)
    p.add_argument("--steps-vector", type=int, default=200)
    p.add_argument("--threads", type=int, default=0,
                   help="threads of the vector env (0: its default)")
    p.add_argument("--rl-model", help="compare this SB3 model (train_rl_driver.py) with the "
                                      "paper's driver; skips the throughput part")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--training-roads", action="store_true",
                   help="evaluate on the training roads (default: unseen preset seeds)")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--json", help="write the results to this JSON file")
    args = p.parse_args(argv)
    results: dict[str, Any] = {"python": sys.version.split()[0], "numpy": np.__version__,
                               "gymnasium": gym.__version__, "cpus": os.cpu_count(),
                               "cpu": cpu_model()}
    if args.rl_model:
        results["rl"] = rl_comparison(args)
        for name, r in results["rl"].items():
            if isinstance(r, dict) and "rms_y_median_m" in r:
                print(f"{name:70s} RMS y median {100 * r['rms_y_median_m']:6.2f} cm, mean "
                      f"{100 * r['rms_y_mean_m']:6.2f} cm, max {100 * r['rms_y_max_m']:6.2f} cm, "
                      f"left the road {r['left_road']}/{args.episodes}")
    else:
        print(f"throughput on {cpu_model()}: {args.repeats} repeats, {args.num_envs} sub-envs, "
              f"load {os.getloadavg()[0]:.2f}", flush=True)
        results["throughput"] = r = throughput(args)
        med = r["median_steps_per_s"]
        print(f"\ncompile (first reset + step): single {r['compile_single_s']:.1f} s, vector "
              f"{r['compile_vector_s']:.1f} s; vector env threads: {r['vector_threads']}")
        print("median steps/s (vector: env-steps/s):")
        for k, v in med.items():
            print(f"  {k:22s} {v:14,.0f}   per CPU-s {r['median_steps_per_cpu_s'][k]:14,.0f}"
                  f"   (episode ends per step/run: {r['episode_ends'][k]:.2f})")
        print("ratios (target):")
        for k, v in r["ratios"].items():
            tgt = r["targets"].get(k)
            verdict = "" if tgt is None else (" PASS" if v >= tgt else " FAIL")
            print(f"  {k:30s} {v:10.3f}" + ("" if tgt is None else f"   (>= {tgt:g}){verdict}"))
        pv = r["preview"]
        print(f"preview profile in the vector env's kernel: {pv['preview_ns_per_point']:.2f} ns "
              f"per point, {pv['preview_ns_per_row']:.0f} ns per sub-env step "
              f"({pv['preview_points']} points; thread CPU time)")
        print(f"load average before/after: {r['load_before'][0]:.2f} / {r['load_after'][0]:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
