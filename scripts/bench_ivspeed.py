"""The reproduce path's CMA-ES/ML stage on paper-campaign records: CPU time and exact results.

Runs ``identify(rec, rec.road, car, method="cmaes", objective="ml", seed=episode_seed(e),
intervals="profile")`` exactly as ``reproduce --scale paper``'s identification stage does
(:func:`fatigue_sim.identification.campaign_worker.run_task`), one numba thread, and records
per record the CPU time (``time.process_time``) of the whole call, of the identifier and of the
intervals, together with every number the campaign row keeps (estimate, cost, interval end
points, at_bound flags, interval flags, ML point, evaluation counts).

    # one code version (the one on PYTHONPATH), JSON to stdout
    python scripts/bench_ivspeed.py run --dataset D --ids 0,360 --repeats 3
    # old (a copy of main) against new, alternating in the same run, with the exactness check
    python scripts/bench_ivspeed.py compare --dataset D --old /tmp/old --new . --repeats 3
    # CPU per phase of the profile intervals (the code on PYTHONPATH)
    python scripts/bench_ivspeed.py phases --dataset D
    # the code on PYTHONPATH against a finished campaign's rows (any episodes)
    python scripts/bench_ivspeed.py verify --dataset D --ids 0,5,9 --parquet P

``compare`` starts one child process per (version, repeat), alternating old and new, and
reports the median CPU seconds per record by road kind and whether every number is identical
(``==`` on floats, bit for bit). With ``--parquet`` it also checks the new results against a
finished campaign's ``cmaes-ml.parquet`` (the README's paper-scale results).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

GENTLE = (0, 360, 720, 1080, 1429, 1789, 2149, 2509)
LARGE = (10, 370, 730, 1090, 1439, 1799, 2159, 2519)


def run(dataset: str, ids: list[int], profile: str | None = None) -> list[dict]:
    """Identify each episode as the paper scale does; per-record CPU times and results."""
    import numba

    numba.set_num_threads(1)
    from fatigue_sim.dataset import load
    from fatigue_sim.identification import identify
    from fatigue_sim.identification import intervals as _iv
    from fatigue_sim.identification.campaign_spec import IdentificationSpec
    from fatigue_sim.identification.campaign_worker import _replay_vehicle
    from fatigue_sim.identification.options import IdentifyOptions

    cpu_iv = [0.0]
    profile_method = _iv.INTERVALS["profile"]

    def timed_profile(task):  # the CPU time of the interval stage alone
        c0 = time.process_time()
        try:
            return profile_method(task)
        finally:
            cpu_iv[0] = time.process_time() - c0

    _iv.INTERVALS["profile"] = timed_profile
    ds = load(dataset, verify="size")
    spec = IdentificationSpec(methods=("cmaes",), objectives=("ml",), seed=0,
                              settings=IdentifyOptions(budget=None, intervals="profile"),
                              episode_ids=tuple(ids))
    kwargs = spec.settings.to_dict()
    recs = [ds.episode(i) for i in ids]
    # warm-up: compile (or load) the kernels outside the timed calls
    r0 = recs[0]
    identify(r0, r0.road, _replay_vehicle(r0), method="cmaes", objective="ml", seed=1,
             budget=300, intervals="wald", check_stability=True)
    prof = None
    if profile:
        import cProfile

        prof = cProfile.Profile()
    out = []
    for i, rec in zip(ids, recs):
        c0, t0 = time.process_time(), time.perf_counter()
        if prof is not None:
            prof.enable()
        res = identify(rec, rec.road, _replay_vehicle(rec), method="cmaes", objective="ml",
                       seed=spec.episode_seed(i), **kwargs)
        if prof is not None:
            prof.disable()
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        ivs = {k: [v.low, v.high, list(v.at_bound), v.flag, v.method, v.estimate]
               for k, v in res.intervals.items()}
        out.append({
            "episode": i, "seed": spec.episode_seed(i), "road_kind": rec.info["road_kind"],
            "cpu": cpu, "wall": wall,
            "t_identifier": res.timings.get("identifier"),
            "t_intervals": res.timings.get("intervals"), "cpu_intervals": cpu_iv[0],
            "x": res.x.tolist(), "cost": res.cost, "n_evals": res.n_evals,
            "n_evals_intervals": res.n_evals_intervals, "intervals": ivs,
            "ml_params": res.info.get("ml_params"),
            "interval_flags": res.info.get("interval_flags"), "message": res.message,
            "sigma": res.sigma, "flags": list(res.flags),
            "stable": None if res.stability is None else res.stability["stable"]})
    if prof is not None:
        prof.dump_stats(profile)
    return out


def phases(dataset: str, ids: list[int]) -> dict:
    """CPU time per phase of ``profile_intervals`` (the outermost phase counts), the part of it
    inside the single-point forward-mode call, and the Gauss–Newton calls per phase; means per
    record by road kind (the same identify() call as :func:`run`)."""
    import collections

    import numba

    numba.set_num_threads(1)
    import fatigue_sim.identification.intervals as iv
    import fatigue_sim.identification.uncertainty as un
    from fatigue_sim.dataset import load
    from fatigue_sim.identification import identify
    from fatigue_sim.identification.campaign_spec import IdentificationSpec
    from fatigue_sim.identification.campaign_worker import _replay_vehicle
    from fatigue_sim.identification.objective import ReplayObjective
    from fatigue_sim.identification.options import IdentifyOptions

    ds = load(dataset, verify="size")
    spec = IdentificationSpec(methods=("cmaes",), objectives=("ml",), seed=0,
                              settings=IdentifyOptions(budget=None, intervals="profile"),
                              episode_ids=tuple(ids))
    state: dict[str, str | None] = {"phase": None}
    cpu: collections.Counter = collections.Counter()
    kern: collections.Counter = collections.Counter()
    calls: collections.Counter = collections.Counter()

    def in_kernel(f):
        def g(self, X):
            c0 = time.process_time()
            try:
                return f(self, X)
            finally:
                kern[state["phase"] or "other"] += time.process_time() - c0
                calls[state["phase"] or "other"] += 1
        return g

    for name in ("normal_equations", "normal_equations_point"):  # the latter: ivspeed on
        if hasattr(ReplayObjective, name):
            setattr(ReplayObjective, name, in_kernel(getattr(ReplayObjective, name)))

    def phase(name, f):
        def g(*a, **k):
            if state["phase"] is not None:
                return f(*a, **k)
            state["phase"] = name
            c0 = time.process_time()
            try:
                return f(*a, **k)
            finally:
                cpu[name] += time.process_time() - c0
                state["phase"] = None
        return g

    un.local_minima = phase("local_minima", un.local_minima)
    un._walk = phase("walks", un._walk)
    un._hull = phase("exits (hull)", un._hull)
    un.merge_basins = phase("merge_basins (later passes)", un.merge_basins)
    un.wald_covariance = phase("wald", un.wald_covariance)
    un.ml_refine = phase("basin descents (lm)", un.ml_refine)
    iv.ml_refine = phase("first ml_refine", iv.ml_refine)
    r0 = ds.episode(ids[0])
    identify(r0, r0.road, _replay_vehicle(r0), method="cmaes", objective="ml", seed=1,
             budget=300, intervals="wald")
    out: dict = {}
    for e in ids:
        rec = ds.episode(e)
        cpu.clear()
        kern.clear()
        calls.clear()
        identify(rec, rec.road, _replay_vehicle(rec), method="cmaes", objective="ml",
                 seed=spec.episode_seed(e), **spec.settings.to_dict())
        d = out.setdefault(rec.info["road_kind"], {"records": 0, "phases": {}})
        d["records"] += 1
        for ph in set(cpu) | set(calls):
            row = d["phases"].setdefault(ph, [0.0, 0.0, 0])
            row[0] += cpu[ph]
            row[1] += kern[ph]
            row[2] += calls[ph]
    for kind, d in out.items():
        n = d["records"]
        print(f"\n{kind}: {n} records, mean per record")
        print("| phase | CPU ms | in the forward-mode call ms | Gauss-Newton calls |")
        print("|---|---|---|---|")
        for ph, (c, k, m) in sorted(d["phases"].items(), key=lambda t: -t[1][0]):
            print(f"| {ph} | {1e3 * c / n:.0f} | {1e3 * k / n:.0f} | {m / n:.0f} |")
    return out


def _child(pythonpath: str, dataset: str, ids: list[int], cache: str) -> list[dict]:
    env = {**os.environ, "PYTHONPATH": pythonpath, "NUMBA_CACHE_DIR": cache,
           "NUMBA_NUM_THREADS": "1"}
    cmd = [sys.executable, __file__, "run", "--dataset", dataset,
           "--ids", ",".join(map(str, ids))]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if p.returncode:
        raise RuntimeError(p.stderr[-4000:])
    return json.loads(p.stdout)


def _results(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in ("cpu", "wall", "t_identifier",
                                                     "t_intervals", "cpu_intervals",
                                                     "message")} | {
        "message": r["message"]}


def compare(dataset: str, old: str, new: str, ids: list[int], repeats: int,
            parquet: str | None) -> int:
    runs: dict[str, list[list[dict]]] = {"old": [], "new": []}
    for rep in range(repeats):
        for label, path in (("old", old), ("new", new)) if rep % 2 == 0 else \
                (("new", new), ("old", old)):
            runs[label].append(_child(path, dataset, ids, f"/tmp/numba_ivspeed_{label}"))
            print(f"repeat {rep} {label} done (load {os.getloadavg()[0]:.1f})", file=sys.stderr)
    same = True
    for rep in range(repeats):
        for a, b in zip(runs["old"][rep], runs["new"][rep]):
            if _results(a) != _results(b):
                same = False
                print(f"DIFFERENT episode {a['episode']} (repeat {rep}):")
                for k in _results(a):
                    if _results(a)[k] != _results(b)[k]:
                        print(f"  {k}: old {_results(a)[k]} new {_results(b)[k]}")
    print(f"results identical old vs new, every record and repeat: {same}")
    print("\n| road | records | old CPU s/record (median) | new | ratio | old intervals CPU s |"
          " new | old identifier wall s | new |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind in ("gentle", "large_curvature"):
        med = {}
        for label in ("old", "new"):
            for key in ("cpu", "cpu_intervals", "t_identifier"):
                # per record: median over repeats; then median over records
                per = np.array([[r[key] for r in rr if r["road_kind"] == kind]
                                for rr in runs[label]])
                med[(label, key)] = float(np.median(np.median(per, axis=0)))
        n = sum(r["road_kind"] == kind for r in runs["old"][0])
        print(f"| {kind} | {n} | {med[('old', 'cpu')]:.3f} | {med[('new', 'cpu')]:.3f} | "
              f"{med[('old', 'cpu')] / med[('new', 'cpu')]:.2f}x | "
              f"{med[('old', 'cpu_intervals')]:.3f} | {med[('new', 'cpu_intervals')]:.3f} | "
              f"{med[('old', 't_identifier')]:.3f} | {med[('new', 't_identifier')]:.3f} |")
    if parquet:
        same = check_parquet(parquet, runs["new"][0]) and same
    return 0 if same else 1


def check_parquet(path: str, rows: list[dict]) -> bool:
    """The new results against a finished campaign's rows (the README's paper results)."""
    import pyarrow.parquet as pq

    t = pq.read_table(path).to_pandas().set_index("episode_id")
    cols = {"Tp": "Tp", "Th": "Th", "td": "td", "Tp-td": "Tp_minus_td", "Th+td": "Th_plus_td"}
    ok = True
    for r in rows:
        row = t.loc[r["episode"]]
        checks = [("n_evals", row["n_evals"], r["n_evals"]),
                  ("n_evals_intervals", row["n_evals_intervals"], r["n_evals_intervals"]),
                  ("cost", row["cost"], r["cost"])]
        checks += [(f"est_{c}", row[f"est_{c}"], r["x"][j]) for j, c in
                   enumerate(("Tp", "Th", "td"))]
        for q, c in cols.items():
            checks += [(f"low_{c}", row[f"low_{c}"], r["intervals"][q][0]),
                       (f"high_{c}", row[f"high_{c}"], r["intervals"][q][1])]
        bad = [(k, a, b) for k, a, b in checks if a != b]
        if bad:
            ok = False
            print(f"episode {r['episode']} differs from {path}: {bad}")
    print(f"new results identical to {path} on {len(rows)} records: {ok}")
    return ok


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("run", "compare", "phases", "verify"))
    ap.add_argument("--dataset", default="/work/paper_run/reproduce_paper/dataset")
    ap.add_argument("--ids", default=",".join(map(str, GENTLE + LARGE)))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--old", default="/tmp/ivspeed_old")
    ap.add_argument("--new", default=str(Path(__file__).resolve().parents[1]))
    ap.add_argument("--parquet", default=None)
    ap.add_argument("--profile", default=None, help="run: write cProfile stats here")
    a = ap.parse_args()
    ids = [int(v) for v in a.ids.split(",")]
    if a.mode == "run":
        json.dump(run(a.dataset, ids, a.profile), sys.stdout)
        return 0
    if a.mode == "phases":
        phases(a.dataset, ids)
        return 0
    if a.mode == "verify":  # the code on PYTHONPATH against a finished campaign's rows
        return 0 if check_parquet(a.parquet, run(a.dataset, ids)) else 1
    return compare(a.dataset, a.old, a.new, ids, a.repeats, a.parquet)


if __name__ == "__main__":
    raise SystemExit(main())
