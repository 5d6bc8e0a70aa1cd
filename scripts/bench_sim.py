"""Benchmark: closed-loop simulation, one episode and batches, per threading layer (issue 13).

1024 episodes × 60 s at 100 Hz on the paper road (its default speed profile, paper driver with
fatigue-level parameters and noise), and one 60-s episode. Every figure is a median; each
threading layer (``NUMBA_THREADING_LAYER`` = omp, workqueue, tbb if installed) is measured in a
child process of its own, on a quiet host and with another CPU-bound job running (a busy-loop
process per CPU started beside the child: the "busy host" rows). Printed beside each figure:

- the one-episode time of the default path against the one-thread time *in the same run*
  (interleaved; the target is ≤ 1.2×) and against a forced two-thread launch (the old path);
- vehicle-steps/s per wall second and per CPU second of the process (``time.process_time``:
  the per-core figure, robust to a shared host);
- the arithmetic limit: FLOPS_PER_STEP over a measured scalar peak (float64, no fastmath).

    .venv/bin/python scripts/bench_sim.py [--episodes 1024] [--repeats 5] [--json out.json]
    .venv/bin/python scripts/bench_sim.py --child omp   # one layer, in this process
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from fatigue_sim.machine import cpu_model

FLOPS_PER_STEP = 420
"""Floating-point operations of one closed-loop step (counted in the source of
``closed_loop_kernel``, one Newton iteration of the projection, the usual case): projection
~100 (a frame evaluation with sqrt and division, one Newton update), sensing ~25, the Catmull-Rom
preview value f_p from four centreline points ~135, command, delay and lag ~35, the exact
vehicle step with Simpson's rule and the small-angle rotation ~115, station guess ~12."""

LAYERS = ("omp", "workqueue", "tbb")


def scalar_peak_flops() -> float:
    """Measured float64 flop rate of independent scalar multiply-add chains (numba, no
    fastmath): the peak the scalar, dependency-bound closed-loop step can approach."""
    from numba import njit

    @njit(cache=False)
    def chains(n, a, b):
        x0 = x1 = x2 = x3 = x4 = x5 = x6 = x7 = 1.0
        for _ in range(n):
            x0 = x0 * a + b
            x1 = x1 * a + b
            x2 = x2 * a + b
            x3 = x3 * a + b
            x4 = x4 * a + b
            x5 = x5 * a + b
            x6 = x6 * a + b
            x7 = x7 * a + b
        return x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7

    chains(10, 0.999, 1e-3)
    n = 5_000_000
    best = math.inf
    for _ in range(5):
        t = time.process_time()
        chains(n, 0.999999, 1e-9)
        best = min(best, time.process_time() - t)
    return 16 * n / best


def _burners(k: int) -> list[subprocess.Popen]:
    code = "import time\nt=time.time()\nwhile time.time()-t<600: pass\n"
    return [subprocess.Popen([sys.executable, "-c", code]) for _ in range(k)]


def child(args: argparse.Namespace) -> dict[str, Any]:
    """Measure the current threading layer in this process."""
    import numba

    t0 = time.perf_counter()
    from fatigue_sim import DriverParams, Road, VehicleParams, simulate
    from fatigue_sim import _kernels as K

    road = Road.preset("paper", seed=0)
    veh = VehicleParams()
    rng = np.random.default_rng(0)
    drivers = [DriverParams(float(rng.uniform(1.3, 1.8)), float(rng.uniform(0.08, 0.16)),
                            float(rng.uniform(0.18, 0.35)), math.radians(rng.uniform(0.3, 1.0)))
               for _ in range(args.episodes)]
    simulate(road, veh, drivers[:16], duration=args.duration, seed=list(range(16)))
    simulate(road, veh, drivers[0], duration=1.0, seed=0)
    compile_s = time.perf_counter() - t0
    n_steps = int(round(args.duration / 0.01))
    default_min = K.PARALLEL_MIN_STEPS

    # one episode: the default path, a forced one-thread launch, a forced all-thread launch and
    # the one-thread path again (A/A), interleaved in a random order so that all see the same host
    # "one_thread_again" is the one-thread path once more: the A/A control, whose paired ratio
    # is the host's noise (a p90 above 1 there is scheduling, not the code)
    single: dict[str, list[float]] = {"default": [], "one_thread": [], "all_threads": [],
                                      "one_thread_again": []}
    single_cpu: dict[str, list[float]] = {k: [] for k in single}
    order = np.random.default_rng(1)  # a fresh order per repeat: no mode always follows another
    for i in range(args.single_repeats):
        for mode in order.permutation(list(single)):
            K.PARALLEL_MIN_STEPS = {"default": default_min, "one_thread": 10**15,
                                    "all_threads": 1, "one_thread_again": 10**15}[mode]
            t, c = time.perf_counter(), time.process_time()
            simulate(road, veh, drivers[i % len(drivers)], duration=args.duration, seed=i)
            single[mode].append(time.perf_counter() - t)
            single_cpu[mode].append(time.process_time() - c)
    K.PARALLEL_MIN_STEPS = default_min
    med = {k: statistics.median(v) for k, v in single.items()}
    # paired ratios (run i of each mode saw the same host): their median and 90th percentile
    pair = [a / b for a, b in zip(single["default"], single["one_thread"])]
    pair_all = [a / b for a, b in zip(single["all_threads"], single["one_thread"])]
    pair_aa = [a / b for a, b in zip(single["one_thread_again"], single["one_thread"])]

    seeds = list(range(args.episodes))
    wall, cpu = [], []
    for _ in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        traj = simulate(road, veh, drivers, duration=args.duration, seed=seeds)
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        assert not traj.diverged.any()
        del traj
    steps = args.episodes * n_steps
    peak = scalar_peak_flops()
    limit = peak / FLOPS_PER_STEP
    return {
        "layer": numba.threading_layer(), "threads": numba.get_num_threads(),
        "episodes": args.episodes,
        "cpu_count": os.cpu_count(), "load": os.getloadavg()[0],
        "compile_or_cache_load_s": compile_s,
        "single_s": med["default"], "single_one_thread_s": med["one_thread"],
        "single_all_threads_s": med["all_threads"],
        "single_cpu_s": {k: statistics.median(v) for k, v in single_cpu.items()},
        "single_ratio_median": statistics.median(pair),
        "single_ratio_p90": float(np.percentile(pair, 90)),
        "single_all_threads_ratio": statistics.median(pair_all),
        "single_all_threads_ratio_p90": float(np.percentile(pair_all, 90)),
        "single_aa_ratio_median": statistics.median(pair_aa),
        "single_aa_ratio_p90": float(np.percentile(pair_aa, 90)),
        "batch_wall_s": statistics.median(wall), "batch_cpu_s": statistics.median(cpu),
        "batch_steps_per_s": steps / statistics.median(wall),
        "batch_steps_per_cpu_s": steps / statistics.median(cpu),
        "single_steps_per_s": n_steps / med["default"],
        "scalar_peak_flops": peak, "flops_per_step": FLOPS_PER_STEP,
        "limit_steps_per_core_s": limit,
    }


def _layer_available(layer: str) -> bool:
    if layer == "omp":
        return True
    try:
        if layer == "tbb":
            import importlib.util

            return importlib.util.find_spec("tbb") is not None or Path(
                sys.prefix, "lib", "libtbb.so.12").exists()
        return True
    except ImportError:
        return False


def run_child(layer: str, args: argparse.Namespace, busy: int) -> dict[str, Any] | None:
    env = dict(os.environ, NUMBA_THREADING_LAYER=layer)
    if layer == "tbb":  # the tbb wheel puts libtbb.so.12 in <prefix>/lib, off the loader path
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            p for p in (str(Path(sys.prefix, "lib")), env.get("LD_LIBRARY_PATH")) if p)
    cmd = [sys.executable, __file__, "--child", layer, "--episodes", str(args.episodes),
           "--repeats", str(args.repeats), "--single-repeats", str(args.single_repeats),
           "--duration", str(args.duration)]
    procs = _burners(busy)
    try:
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=1800)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    if out.returncode != 0:
        print(f"  {layer}: failed ({out.stderr.strip().splitlines()[-1:]})", flush=True)
        return None
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["busy_jobs"] = busy
    return res


def report(r: dict[str, Any]) -> None:
    host = "busy host" if r["busy_jobs"] else "host as is"
    print(f"  {r['layer']:9s} ({r['threads']} threads, {host}, load {r['load']:.1f}): one episode "
          f"{r['single_s'] * 1e3:6.2f} ms = {r['single_ratio_median']:.2f} x one thread "
          f"(p90 {r['single_ratio_p90']:.2f}; forced {r['threads']} threads "
          f"{r['single_all_threads_ratio']:.2f} x, p90 {r['single_all_threads_ratio_p90']:.2f}; "
          f"A/A one thread against itself p90 {r['single_aa_ratio_p90']:.2f});"
          f" batch {r['batch_steps_per_s'] / 1e6:5.2f} M "
          f"steps/s, {r['batch_steps_per_cpu_s'] / 1e6:5.2f} M per CPU-s (limit "
          f"{r['limit_steps_per_core_s'] / 1e6:.0f} M)", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1024)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3, help="batch repeats")
    ap.add_argument("--single-repeats", type=int, default=60)
    ap.add_argument("--layers", default=",".join(LAYERS))
    ap.add_argument("--no-busy", action="store_true", help="skip the busy-host rows")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args)))
        return
    ncpu = os.cpu_count() or 1
    print(f"fatigue_sim.simulate, paper road, {args.episodes} x {args.duration:g} s at 100 Hz; "
          f"{cpu_model()}, {ncpu} CPUs, load {os.getloadavg()[0]:.2f}", flush=True)
    rows = []
    for layer in args.layers.split(","):
        if not _layer_available(layer):
            print(f"  {layer}: not installed", flush=True)
            continue
        for busy in ((0,) if args.no_busy else (0, ncpu)):
            r = run_child(layer, args, busy)
            if r is not None:
                report(r)
                rows.append(r)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"cpu_count": ncpu, "cpu": cpu_model(), "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
