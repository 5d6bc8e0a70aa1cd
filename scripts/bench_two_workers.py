"""Throughput of two identification processes on this machine against one (CPU time per record
and wall time of the same workload alone and as two concurrent copies).

    python scripts/bench_two_workers.py            # 6 + 6 paper-campaign episodes, RCQGA/J_E

The paper scale runs one identification per worker process; this is the factor its wall time
divides by on a machine's cores (issue 13 assumed 1.2x for the two vCPUs here).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WORK = """
import sys, time, numpy as np, numba
numba.set_num_threads(1)
from fatigue_sim.dataset import load
from fatigue_sim.identification import identify
ds = load(sys.argv[1])
w = ds.episode(0)
identify(w, w.road, w.driver_vehicle, method="rcqga", objective="paper", budget=180,
         intervals="none", check_stability=False)
t0 = time.perf_counter(); cpu = []
for kind in ("gentle", "large_curvature"):
    ids = ds.select(road_kind=kind)
    for e in ids[np.linspace(0, len(ids) - 1, 6).round().astype(int)]:
        rec = ds.episode(int(e)); c = time.process_time()
        identify(rec, rec.road, rec.driver_vehicle, method="rcqga", objective="paper",
                 seed=int(e), intervals="none", check_stability=False)
        cpu.append(time.process_time() - c)
print(time.perf_counter() - t0, float(np.median(cpu)))
"""


def main() -> int:
    from fatigue_sim.campaign import PAPER
    from fatigue_sim.dataset import generate

    with tempfile.TemporaryDirectory() as tmp:
        ds = Path(tmp) / "ds"
        generate(dataclasses.replace(PAPER, name="paper_r1", repetitions=1), ds, progress=False,
                 workers=1)
        cmd = [sys.executable, "-c", WORK, str(ds)]
        subprocess.run(cmd, check=True, capture_output=True)  # compile once
        t = time.perf_counter()
        one = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.split()
        alone = time.perf_counter() - t
        t = time.perf_counter()
        ps = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True) for _ in range(2)]
        two = [p.communicate()[0].split() for p in ps]
        both = time.perf_counter() - t
    print(f"one process: {alone:.1f} s wall, {float(one[1]):.2f} s CPU per record (median)")
    print(f"two processes: {both:.1f} s wall, {float(two[0][1]):.2f} / {float(two[1][1]):.2f} s "
          f"CPU per record")
    print(f"throughput of two against one: {2 * alone / both:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
