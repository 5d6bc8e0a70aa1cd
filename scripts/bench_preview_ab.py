"""The vector env's preview profile, code against code: ns per point, alternating runs.

    python scripts/bench_preview_ab.py TREE_A TREE_B [--runs 4] [--hot]

Each TREE is a checkout of this repository (``git worktree add /tmp/a COMMIT``); each run is a
fresh process importing that tree's ``fatigue_sim`` (own numba cache per tree under
``$NUMBA_CACHE_DIR`` or a temporary directory), stepping a 1024-sub-env vector env 200 steps and
timing ``bench_env.preview_cost`` (thread CPU, median of 15 × 20 calls). ``--hot`` also times
every row put on row 0's state (one road window: the cache-resident case).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import sys, numpy as np, gymnasium
tree, hot = sys.argv[1], sys.argv[2] == "1"
sys.path[:0] = [tree, tree + "/scripts"]
import fatigue_sim
assert fatigue_sim.__file__.startswith(tree), fatigue_sim.__file__
from bench_env import preview_cost
v = gymnasium.make_vec("fatigue_sim/LaneFollowing-v0", num_envs=1024,
                       vectorization_mode="vector_entry_point")
v.reset(seed=0)
rng = np.random.default_rng(0)
for _ in range(200):
    v.step(rng.uniform(-0.01, 0.01, size=(1024, 1)).astype(np.float32))
out = [preview_cost(v, 15)["preview_ns_per_point"]]
if hot:
    c = v.unwrapped._core
    c.RI[:] = c.RI[0]; c.RF[:] = c.RF[0]; c.ST[:] = c.ST[0]
    out.append(preview_cost(v, 15)["preview_ns_per_point"])
print(*out)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", type=Path)
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--hot", action="store_true")
    a = ap.parse_args()
    base = Path(os.environ.get("NUMBA_CACHE_DIR") or tempfile.mkdtemp(prefix="pv_ab_"))
    res: dict[Path, list[list[float]]] = {t: [] for t in a.trees}
    for i in range(a.runs + 1):  # run 0 compiles, untimed
        for k, t in enumerate(a.trees):
            env = dict(os.environ, NUMBA_CACHE_DIR=str(base / f"tree{k}"))
            p = subprocess.run([sys.executable, "-c", CHILD, str(t.resolve()), str(int(a.hot))],
                               env=env, capture_output=True, text=True, check=True)
            if i:
                res[t].append([float(x) for x in p.stdout.split()])
    for t, runs in res.items():
        cold = [r[0] for r in runs]
        line = (f"{t}: cold {min(cold):.2f}–{max(cold):.2f} ns/point "
                f"(median {statistics.median(cold):.2f})")
        if a.hot:
            hot = [r[1] for r in runs]
            line += f", hot {min(hot):.2f}–{max(hot):.2f} (median {statistics.median(hot):.2f})"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
