"""What a first run pays: numba compiling (empty cache) or loading its cache, and first page faults.

    NUMBA_CACHE_DIR=$(mktemp -d) python scripts/bench_cold_start.py   # cold: compiles
    python scripts/bench_cold_start.py                                # warm: loads the cache

Times (wall, seconds) the import, one 60-s episode of ``simulate`` (the serial kernel), then two
batches of 1024 episodes (the parallel kernel; the first also touches the ~0.7 GB record's pages
for the first time). Run it twice with the same ``NUMBA_CACHE_DIR`` to see cold and warm.
"""

from __future__ import annotations

import math
import os
import time

t0 = time.perf_counter()
from fatigue_sim import DriverParams, Road, VehicleParams, simulate  # noqa: E402
from fatigue_sim.machine import machine_line  # noqa: E402

road, car = Road.preset("paper", seed=0), VehicleParams()
drv = DriverParams(1.4, 0.1, 0.2, noise_std=math.radians(0.5))
t1 = time.perf_counter()
simulate(road, car, drv, duration=60.0, seed=0)
t2 = time.perf_counter()
times = []
for _ in range(2):
    w = time.perf_counter()
    simulate(road, car, [drv] * 1024, seed=list(range(1024)), duration=60.0)
    times.append(time.perf_counter() - w)
print(f"{machine_line()}; NUMBA_CACHE_DIR={os.environ.get('NUMBA_CACHE_DIR', '(default)')}")
print(f"import {t1 - t0:.1f} s, first episode {t2 - t1:.2f} s, first 1024-episode batch "
      f"{times[0]:.2f} s, second {times[1]:.2f} s")
