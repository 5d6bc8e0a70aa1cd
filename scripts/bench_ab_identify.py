"""CPU time per record of the paper scale's two pipelines, for two source trees in alternating
processes (an A/B comparison on a shared host).

    git worktree add --detach /tmp/old <rev>
    python scripts/bench_ab_identify.py /tmp/old . --rounds 2 [--dataset DIR]

Each tree runs in its own process (``PYTHONPATH=<tree>``, its own numba cache) on the same
paper-campaign episodes (3 gentle + 3 large-curvature; a one-repetition paper campaign is
generated when no ``--dataset`` is given): RCQGA/J_E at the paper budget and CMA-ES/ML with
profile intervals, as ``reproduce --scale paper`` runs them, one numba thread, CPU seconds per
record. Prints the median per road kind and pipeline for each tree and round.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

WORK = """
import sys, time, collections, numpy as np, numba
numba.set_num_threads(1)
from fatigue_sim.dataset import load
from fatigue_sim.identification import identify
ds = load(sys.argv[1])
w = ds.episode(0)
for m, o, iv in (("rcqga", "paper", "none"), ("cmaes", "ml", "profile")):  # compile
    identify(w, w.road, w.driver_vehicle, method=m, objective=o, intervals=iv, budget=180)
d = collections.defaultdict(list)
for kind in ("gentle", "large_curvature"):
    ids = ds.select(road_kind=kind)
    for e in ids[np.linspace(0, len(ids) - 1, 3).round().astype(int)]:
        rec = ds.episode(int(e))
        for m, o, iv in (("rcqga", "paper", "none"), ("cmaes", "ml", "profile")):
            c = time.process_time()
            identify(rec, rec.road, rec.driver_vehicle, method=m, objective=o, seed=int(e),
                     intervals=iv)
            d[(kind, m)].append(time.process_time() - c)
print("  ".join(f"{k}/{m} {np.median(v):.3f}" for (k, m), v in d.items()))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs=2, help="two source trees (PYTHONPATH roots): A and B")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--dataset", help="a paper-campaign dataset directory to use")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ds = a.dataset
        if ds is None:
            from fatigue_sim.campaign import PAPER
            from fatigue_sim.dataset import generate

            ds = str(Path(tmp) / "ds")
            generate(dataclasses.replace(PAPER, name="paper_r1", repetitions=1), ds,
                     progress=False, workers=1)
        ds = str(Path(ds).absolute())
        for r in range(a.rounds):
            for label, tree in zip("AB", a.trees):
                env = {**os.environ, "PYTHONPATH": str(Path(tree).absolute()),
                       "NUMBA_CACHE_DIR": str(Path(tmp) / f"numba_{label}")}
                # cwd: ``python -c`` puts the working directory before PYTHONPATH
                out = subprocess.run([sys.executable, "-c", WORK, ds], env=env, cwd=tmp,
                                     check=True, capture_output=True, text=True).stdout.strip()
                print(f"round {r + 1} {label} ({tree}): {out}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
