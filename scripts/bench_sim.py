"""Benchmark: batched closed-loop simulation throughput (issue 2).

1024 episodes × 60 s at 100 Hz on the paper road (its default speed profile, paper driver with
fatigue-level parameters and noise), plus the single-episode figure. Reports vehicle-steps/s as the
median of repeated runs, the first call separately (on this VM the first touch of fresh memory
costs ~1 s per 0.6 GB), and the numba compile/cache-load time outside the timed region.

    .venv/bin/python scripts/bench_sim.py [--episodes 1024] [--repeats 5] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time

import numba
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1024)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()

    t0 = time.perf_counter()
    from fatigue_sim import DriverParams, Road, VehicleParams, simulate

    road = Road.preset("paper", seed=0)
    veh = VehicleParams()
    rng = np.random.default_rng(0)
    drivers = [DriverParams(float(rng.uniform(1.3, 1.8)), float(rng.uniform(0.08, 0.16)),
                            float(rng.uniform(0.18, 0.35)), math.radians(rng.uniform(0.3, 1.0)))
               for _ in range(args.episodes)]
    simulate(road, veh, drivers[:2], duration=1.0, seed=[0, 1])  # compile or load the cache
    simulate(road, veh, drivers[0], duration=1.0, seed=0)
    compile_s = time.perf_counter() - t0

    n_steps = int(round(args.duration / 0.01))
    singles = []
    for i in range(max(10, args.repeats)):
        t = time.perf_counter()
        simulate(road, veh, drivers[i], duration=args.duration, seed=i)
        singles.append(time.perf_counter() - t)
    single = statistics.median(singles)

    seeds = list(range(args.episodes))
    times = []
    for _ in range(args.repeats + 1):
        t = time.perf_counter()
        traj = simulate(road, veh, drivers, duration=args.duration, seed=seeds)
        times.append(time.perf_counter() - t)
        assert not traj.diverged.any()
        del traj
    first, rest = times[0], times[1:]
    steps = args.episodes * n_steps
    res = {
        "episodes": args.episodes, "steps_per_episode": n_steps, "threads": numba.get_num_threads(),
        "cpu_count": os.cpu_count(), "compile_or_cache_load_s": compile_s,
        "single_episode_s": single, "single_steps_per_s": n_steps / single,
        "batch_first_call_s": first, "batch_first_call_steps_per_s": steps / first,
        "batch_median_s": statistics.median(rest),
        "batch_median_steps_per_s": steps / statistics.median(rest),
        "batch_all_s": times,
    }
    print(f"fatigue_sim.simulate on the paper road, {args.duration:g} s at 100 Hz, "
          f"{res['threads']} numba threads")
    print(f"  compile / cache load (untimed)   {compile_s:8.2f} s")
    print(f"  single episode (median of {len(singles)})   {single * 1e3:8.2f} ms  "
          f"{res['single_steps_per_s'] / 1e6:6.2f} M steps/s")
    print(f"  batch of {args.episodes}, first call      {first:8.3f} s   "
          f"{res['batch_first_call_steps_per_s'] / 1e6:6.2f} M steps/s")
    print(f"  batch of {args.episodes}, median of {len(rest)}     {res['batch_median_s']:8.3f} s   "
          f"{res['batch_median_steps_per_s'] / 1e6:6.2f} M steps/s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
