"""The non-identification stages of ``reproduce`` (issue 13, round 4): the tracking section and
the cold warm-up.

    python scripts/bench_stages.py tracking --scale paper --workers 2 --out sec.json
        run_tracking(SETTINGS[scale]) on N workers: wall time, host load; the section (JSON,
        as section.json) for comparison with another run (``compare``)
    python scripts/bench_stages.py compare a.json b.json
        are two sections identical apart from "seconds"?
    python scripts/bench_stages.py warmup --scale paper --workers 2 --cache DIR
        stages.warm_up from the (empty or new) numba cache DIR: wall time, host load
    python scripts/bench_stages.py compiles --cache DIR
        in a fresh one-thread process using cache DIR (as a stage's worker): generate a
        4-episode campaign of the paper's design, identify two records with both paper
        pipelines, run a quick tracking drive; then, on all numba threads as the parent does,
        the analysis's replays of that campaign; prints the numba compiles (0 after a warm-up)

``warmup`` and ``compiles`` set NUMBA_CACHE_DIR before numba is imported.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path


def _tracking(args: argparse.Namespace) -> None:
    from fatigue_sim._storage import json_bytes
    from fatigue_sim.reproduce import tracking as rt
    from fatigue_sim.reproduce.report import _clean

    t0, c0 = time.perf_counter(), time.process_time()
    d = rt.run_tracking(rt.SETTINGS[args.scale], None, False, workers=args.workers)
    print(f"tracking {args.scale}, {args.workers} worker(s): wall {time.perf_counter() - t0:.1f} s"
          f", parent CPU {time.process_time() - c0:.1f} s, load {os.getloadavg()}")
    if args.out:
        Path(args.out).write_bytes(json_bytes(_clean(d)))


def _compare(args: argparse.Namespace) -> None:
    a, b = (json.loads(Path(p).read_text()) for p in args.files)
    sa, sb = a.pop("seconds"), b.pop("seconds")
    print(f"identical apart from seconds: {a == b} ({sa:.1f} s, {sb:.1f} s)")


def _warmup(args: argparse.Namespace) -> None:
    from fatigue_sim.reproduce import stages
    from fatigue_sim.reproduce.spec import resolve_spec

    spec = resolve_spec(args.scale)
    scratch = Path(tempfile.mkdtemp(prefix="bench_stages_")) / ".warmup"
    t0 = time.perf_counter()
    stages.warm_up(spec, spec.effective_campaign(), scratch, workers=args.workers)
    print(f"warm-up {args.scale}, {args.workers} worker(s), cache {args.cache}: wall "
          f"{time.perf_counter() - t0:.1f} s, load {os.getloadavg()}")


def _compiles(args: argparse.Namespace) -> None:
    import numba
    from numba.core import event

    from fatigue_sim.dataset import generate, load
    from fatigue_sim.identification import identify
    from fatigue_sim.reproduce import tracking as rt
    from fatigue_sim.reproduce.spec import resolve_spec

    threads = numba.get_num_threads()
    numba.set_num_threads(1)  # as a stage's worker
    seen: list[str] = []

    class Listener(event.Listener):
        def on_start(self, ev: event.Event) -> None:
            pass

        def on_end(self, ev: event.Event) -> None:
            d = ev.data["dispatcher"]
            seen.append(f"{d.py_func.__module__}.{d.py_func.__name__}")

    spec = resolve_spec("paper")
    camp = spec.effective_campaign()
    out = Path(tempfile.mkdtemp(prefix="bench_stages_")) / "ds"
    small = camp.replace(name="compiles", profiles=camp.profiles[:2], levels=camp.levels[:2],
                         vehicles=camp.vehicles[:1], repetitions=1, duration=60.0,
                         episodes_per_part=2)
    with event.install_listener("numba:compile", Listener()):
        generate(small, out, workers=1, progress=False)
        ds = load(out)
        for e in (0, len(ds.episodes) - 1):
            rec = ds.episode(e)
            for p in spec.pipelines:
                identify(rec, rec.road, rec.driver_vehicle, method=p.method,
                         objective=p.objective, budget=400, seed=1, intervals=p.intervals,
                         check_stability=True)
        rt.run_drive(rt._drive_tasks(rt.SETTINGS["quick"])[0])
        worker = len(seen)
        numba.set_num_threads(threads)  # as the parent: the analysis's replays
        from fatigue_sim.reproduce.replay import track_differences

        frame = ds.episodes.to_pandas()[["episode_id", "Tp", "Th", "td"]]
        track_differences(ds, {"truth": frame})
    print(f"as a worker: {worker} numba compiles; as the parent ({threads} threads): "
          f"{len(seen) - worker}")
    print(f"numba compiles: {len(seen)} {sorted(set(seen))}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("tracking")
    t.add_argument("--scale", default="quick", choices=("quick", "paper"))
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--out")
    c = sub.add_parser("compare")
    c.add_argument("files", nargs=2)
    w = sub.add_parser("warmup")
    w.add_argument("--scale", default="paper", choices=("quick", "paper"))
    w.add_argument("--workers", type=int, default=2)
    w.add_argument("--cache", required=True)
    k = sub.add_parser("compiles")
    k.add_argument("--cache", required=True)
    args = p.parse_args()
    if getattr(args, "cache", None):
        if "numba" in sys.modules:
            raise SystemExit("numba was imported before NUMBA_CACHE_DIR could be set")
        os.environ["NUMBA_CACHE_DIR"] = args.cache
    {"tracking": _tracking, "compare": _compare, "warmup": _warmup,
     "compiles": _compiles}[args.what](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
