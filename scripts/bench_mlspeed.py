"""Issue 13, round 4: the CMA-ES/ML pipeline of ``reproduce --scale paper``, old code against new.

Each child process runs ``identify(rec, rec.road, car, method="cmaes", objective="ml",
seed=episode_seed(e), intervals="profile")`` exactly as the paper scale's identification stage
does, one numba thread, and returns per record the CPU time (``time.process_time``) and a
pickle of every field of the :class:`IdentificationResult` except the wall-clock ones
(``wall_time``, ``timings``) and the objective handle. ``compare`` alternates old and new child
processes (old, new, new, old, ...; the host is shared), checks that the pickles are identical
byte for byte on every record and repeat, and prints the median CPU seconds per record by road
kind (median over repeats per record, then over records).

    python scripts/bench_mlspeed.py compare --old /tmp/mlspeed_old --new . --repeats 3 \\
        --ids 0,360,720,1080,1429,1789,2149,2509,10,370,730,1090
    # CPU per record of pycma's ask / tell / stop and of the objective (code on PYTHONPATH)
    python scripts/bench_mlspeed.py cma --ids 0,360,720,1080
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import pickle
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DATASET = "/work/paper_run2/reproduce_paper/dataset"
# gentle (road kind "gentle") and large-curvature episodes spread over the paper campaign
GENTLE = (0, 360, 720, 1080, 1429, 1789, 2149, 2509, 181, 541, 901, 1261)
LARGE = (10, 370, 730, 1090, 1439, 1799, 2159, 2519, 191, 551, 911, 1271)
_VOLATILE = ("wall_time", "timings", "_objective")


def _fields(res: object) -> dict:
    import dataclasses

    return {f.name: getattr(res, f.name) for f in dataclasses.fields(res)
            if f.name not in _VOLATILE}


def run(dataset: str, ids: list[int]) -> list[dict]:
    """Identify each episode as the paper scale does: CPU seconds and the pickled result."""
    import numba

    numba.set_num_threads(1)
    from fatigue_sim.dataset import load
    from fatigue_sim.identification import identify
    from fatigue_sim.identification.campaign_spec import IdentificationSpec
    from fatigue_sim.identification.campaign_worker import _replay_vehicle
    from fatigue_sim.identification.options import IdentifyOptions

    ds = load(dataset, verify="size")
    spec = IdentificationSpec(methods=("cmaes",), objectives=("ml",), seed=0,
                              settings=IdentifyOptions(budget=None, intervals="profile"),
                              episode_ids=tuple(ids))
    kwargs = spec.settings.to_dict()
    recs = [ds.episode(i) for i in ids]
    r0 = recs[0]  # warm-up: compile (or load) the kernels outside the timed calls
    identify(r0, r0.road, _replay_vehicle(r0), method="cmaes", objective="ml", seed=1,
             budget=300, intervals="wald", check_stability=True)
    out = []
    for i, rec in zip(ids, recs):
        c0 = time.process_time()
        res = identify(rec, rec.road, _replay_vehicle(rec), method="cmaes", objective="ml",
                       seed=spec.episode_seed(i), **kwargs)
        cpu = time.process_time() - c0
        blob = pickle.dumps(_fields(res), protocol=5)
        out.append({"episode": i, "road_kind": rec.info["road_kind"], "cpu": cpu,
                    "n_evals_intervals": res.n_evals_intervals,
                    "result": base64.b64encode(blob).decode()})
    return out


def cma_phases(dataset: str, ids: list[int]) -> dict[str, float]:
    """CPU ms per record of pycma's ``ask``, ``tell`` and ``stop`` and of the objective
    (``Problem.evaluate``) in the identifier alone (``intervals="none"``), the code on
    PYTHONPATH, one numba thread."""
    import numba

    numba.set_num_threads(1)
    import cma

    from fatigue_sim.dataset import load
    from fatigue_sim.identification import base, identify
    from fatigue_sim.identification.campaign_worker import _replay_vehicle

    cpu = {"ask": 0.0, "tell": 0.0, "stop": 0.0, "objective": 0.0}

    def timed(cls: type, name: str, key: str) -> None:
        f = getattr(cls, name)

        def g(*a: object, **k: object) -> object:
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                cpu[key] += time.process_time() - c0

        setattr(cls, name, g)

    for name in ("ask", "tell", "stop"):
        timed(cma.CMAEvolutionStrategy, name, name)
    timed(base.Problem, "evaluate", "objective")
    ds = load(dataset, verify="size")
    r0 = ds.episode(ids[0])
    identify(r0, r0.road, _replay_vehicle(r0), method="cmaes", objective="ml", seed=1,
             budget=300, intervals="none")
    cpu = dict.fromkeys(cpu, 0.0)
    c0 = time.process_time()
    for i in ids:
        rec = ds.episode(i)
        identify(rec, rec.road, _replay_vehicle(rec), method="cmaes", objective="ml", seed=i,
                 intervals="none")
    out = {k: 1e3 * v / len(ids) for k, v in cpu.items()}
    out["identify (intervals none)"] = 1e3 * (time.process_time() - c0) / len(ids)
    for k, v in out.items():
        print(f"{k}: {v:.1f} ms per record")
    return out


def _child(pythonpath: str, dataset: str, ids: list[int], cache: str) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": pythonpath, "NUMBA_CACHE_DIR": cache,
           "NUMBA_NUM_THREADS": "1"}
    cmd = ["nice", "-n", "15", sys.executable, __file__, "run", "--dataset", dataset,
           "--ids", ",".join(map(str, ids))]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if p.returncode:
        raise RuntimeError(p.stderr[-4000:])
    return json.loads(p.stdout)


def compare(dataset: str, old: str, new: str, ids: list[int], repeats: int) -> int:
    runs: dict[str, list[list[dict]]] = {"old": [], "new": []}
    for rep in range(repeats):
        order = (("old", old), ("new", new)) if rep % 2 == 0 else (("new", new), ("old", old))
        for label, path in order:
            runs[label].append(_child(path, dataset, ids, f"/tmp/numba_mlspeed_{label}"))
            print(f"repeat {rep} {label} done (load {os.getloadavg()[0]:.1f})", file=sys.stderr)
    same = True
    ref = runs["old"][0]
    for label in ("old", "new"):
        for rep in range(repeats):
            for a, b in zip(ref, runs[label][rep]):
                if a["result"] != b["result"]:
                    same = False
                    ra = pickle.loads(base64.b64decode(a["result"]))
                    rb = pickle.loads(base64.b64decode(b["result"]))
                    diff = [k for k in ra if pickle.dumps(ra[k]) != pickle.dumps(rb[k])]
                    print(f"DIFFERENT: episode {a['episode']} {label} repeat {rep}: {diff}")
    kinds = sorted({r["road_kind"] for r in ref})
    counts = ", ".join(f"{k}: {sum(r['road_kind'] == k for r in ref)}" for k in kinds)
    print(f"records: {len(ref)} ({counts}), repeats: {repeats}")
    print(f"every IdentificationResult field identical (pickles byte for byte), old vs new "
          f"and across repeats: {same}")
    print("\n| road | records | old CPU s/record (median) | new | ratio |")
    print("|---|---|---|---|---|")
    for kind in kinds:
        med = {}
        for label in ("old", "new"):
            per = np.array([[r["cpu"] for r in rr if r["road_kind"] == kind]
                            for rr in runs[label]])
            med[label] = float(np.median(np.median(per, axis=0)))
        n = sum(r["road_kind"] == kind for r in ref)
        print(f"| {kind} | {n} | {med['old']:.3f} | {med['new']:.3f} | "
              f"{med['old'] / med['new']:.3f}x |")
    return 0 if same else 1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("run", "compare", "cma"))
    ap.add_argument("--dataset", default=DATASET)
    ap.add_argument("--ids", default=",".join(map(str, GENTLE + LARGE)))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--old", default="/tmp/mlspeed_old")
    ap.add_argument("--new", default=str(Path(__file__).resolve().parents[1]))
    a = ap.parse_args()
    ids = [int(v) for v in a.ids.split(",")]
    if a.mode == "run":
        json.dump(run(a.dataset, ids), sys.stdout)
        return 0
    if a.mode == "cma":
        cma_phases(a.dataset, ids)
        return 0
    return compare(a.dataset, a.old, a.new, ids, a.repeats)


if __name__ == "__main__":
    raise SystemExit(main())
