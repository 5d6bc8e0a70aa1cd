"""Bit-for-bit check of a code change: dump outputs with one version, compare with another.

    PYTHONPATH=OLD NUMBA_CACHE_DIR=/tmp/c_old python scripts/check_bits.py dump old.npz
    PYTHONPATH=NEW NUMBA_CACHE_DIR=/tmp/c_new python scripts/check_bits.py dump new.npz
    python scripts/check_bits.py compare old.npz new.npz

``dump`` writes (1) every output array of ``simulate`` on batches that freeze at different
steps (pairs where one, the other or both freeze), one and two threads, y0/heading0, constant
speeds with s0, SectionDrivers and the correction form (the checks of issue 13 round 3: 240
arrays); (2) objective values, per-channel sums, residuals and per-record costs of both
objectives and both forms on populations of 90, 7, 3 and 1 with t_d on both bounds, at 0.02 s
and near an integer (248 arrays); (3) with ``--identify``, RCQGA/J_E and CMA-ES/ML with profile
intervals (x, cost, evaluation counts, every interval) on 3 + 3 episodes of one repetition of
the paper campaign (42 arrays). ``compare`` lists the arrays whose bytes differ.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

import numpy as np


def _simulate(out: dict) -> None:
    import numba

    from fatigue_sim import DriverParams, Road, VehicleParams, simulate
    from fatigue_sim.drivers import PreviewFollowerDriver, SectionDrivers

    car = VehicleParams()
    rg, rl = Road.preset("gentle", seed=3), Road.preset("large_curvature", seed=1)
    rng = np.random.default_rng(5)
    drv = [DriverParams(float(a), float(b), float(c), float(d)) for a, b, c, d in zip(
        rng.uniform(0.9, 1.8, 25), rng.uniform(0.05, 0.3, 25), rng.uniform(0.1, 0.6, 25),
        rng.uniform(0, 0.03, 25))]
    # unstable drivers: freezes at various steps
    drv[3] = DriverParams(0.5, 0.3, 0.6, 0.02)
    drv[10] = DriverParams(0.4, 0.3, 0.6, 0.0)
    drv[11] = DriverParams(0.45, 0.25, 0.55, 0.01)

    def put(name, tr):
        for f in ("s", "y", "ydot", "yddot", "delta_sw", "X", "Y", "psi", "v", "r", "section",
                  "diverged_at"):
            out[f"sim.{name}.{f}"] = np.asarray(getattr(tr, f))

    for nt in (1, 2):
        numba.set_num_threads(min(nt, numba.config.NUMBA_NUM_THREADS))
        put(f"b25_nt{nt}", simulate(rl, car, drv, duration=40.0, seed=7))
        put(f"b24_nt{nt}", simulate(rg, car, drv[:24], duration=30.0, seed=8))
        put(f"b3_nt{nt}", simulate(rl, car, drv[:3], duration=20.0, seed=[1, 2, 3],
                                   y0=[0.1, -0.2, 0.3], heading0=[0.01, 0.0, -0.02]))
        put(f"first_freezes_nt{nt}", simulate(rl, car, [drv[10], drv[0]], duration=30.0, seed=9))
        put(f"second_freezes_nt{nt}", simulate(rl, car, [drv[0], drv[10]], duration=30.0,
                                               seed=9))
        put(f"both_freeze_nt{nt}", simulate(rl, car, [drv[10], drv[11]], duration=30.0, seed=9))
        put(f"one_nt{nt}", simulate(rl, car, drv[0], duration=60.0, seed=1))
        put(f"const_nt{nt}", simulate(rg, car, drv[:6], speed=[15.0, 20.0, 25.0, 18.0, 22.0, 30.0],
                                      duration=20.0, seed=2, s0=[0, 50, 100, 0, 10, 20]))
        put(f"sections_nt{nt}", simulate(rg, car, [SectionDrivers(drv[i], drv[i + 1])
                                                   for i in range(0, 10, 2)],
                                         duration=60.0, seed=4))
        put(f"correction_nt{nt}", simulate(rl, car, [PreviewFollowerDriver(
            drv[i], car, form="correction", blend=0.5) for i in range(4)], duration=30.0, seed=6))


def _objective(out: dict) -> None:
    import numba

    from fatigue_sim import DriverParams, Road, VehicleParams, simulate
    from fatigue_sim.identification import ObjectiveConfig, ReplayObjective
    from fatigue_sim.identification.objective import check_bounds

    car = VehicleParams()
    truth = DriverParams(1.35, 0.15, 0.30, math.radians(1.0))
    trs = {k: simulate(Road.preset(k, seed=0), car, truth, duration=60.0, seed=1)
           for k in ("gentle", "large_curvature")}
    trs["pool"] = [trs["gentle"], simulate(Road.preset("gentle", seed=2), car,
                                           DriverParams(1.2, 0.1, 0.25, 0.01), duration=30.0,
                                           seed=3)]
    for nt in (1, 2):
        numba.set_num_threads(min(nt, numba.config.NUMBA_NUM_THREADS))
        for rk, tr in trs.items():
            for kind in ("ml", "paper"):
                for form in ("neural", "correction"):
                    obj = ReplayObjective(tr, vehicle=car, config=ObjectiveConfig(kind=kind),
                                          form=form)
                    b = check_bounds(None, obj)
                    key = f"obj.{rk}.{kind}.{form}.nt{nt}"
                    for P in (90, 7, 3, 1):
                        X = b[:, 0] + np.random.default_rng(P).random((P, 3)) * (b[:, 1] - b[:, 0])
                        tds = np.array([b[2, 0], b[2, 1], 0.3, 0.07, 0.02, 0.25, 0.5])
                        X[:, 2] = np.where(np.arange(P) % 2 == 0, tds[np.arange(P) % 7], X[:, 2])
                        X[::3, 1] = b[1, 0]
                        out[f"{key}.P{P}.cost"] = np.asarray(obj(X))
                        out[f"{key}.P{P}.sse"] = np.asarray(obj.sse(X))
                        if P <= 3:
                            out[f"{key}.P{P}.res"] = np.asarray(obj.raw_residuals(X))
                    if rk == "pool":
                        XX = b[:, 0] + np.random.default_rng(9).random((2, 90, 3)) * (
                            b[:, 1] - b[:, 0])
                        out[f"{key}.by_record"] = np.asarray(obj.costs_by_record(XX))


def _identify(out: dict) -> None:
    import numba

    from fatigue_sim.campaign import PAPER
    from fatigue_sim.dataset import generate, load
    from fatigue_sim.identification import identify

    numba.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        generate(dataclasses.replace(PAPER, name="paper_r1", repetitions=1), Path(tmp) / "ds",
                 progress=False, workers=1)
        ds = load(Path(tmp) / "ds")
        for kind in ("gentle", "large_curvature"):
            ids = ds.select(road_kind=kind)
            for e in ids[np.linspace(0, len(ids) - 1, 3).round().astype(int)]:
                rec = ds.episode(int(e))
                for m, o, iv in (("rcqga", "paper", "none"), ("cmaes", "ml", "profile")):
                    r = identify(rec, rec.road, rec.driver_vehicle, method=m, objective=o,
                                 seed=int(e), intervals=iv, check_stability=False)
                    k = f"id.{kind}.{e}.{m}"
                    out[k + ".x"] = np.asarray(r.x)
                    out[k + ".cost"] = np.asarray([r.cost])
                    out[k + ".n_evals"] = np.asarray([r.n_evals, r.n_evals_intervals or 0])
                    if r.intervals:
                        out[k + ".intervals"] = np.asarray(
                            [[v.estimate, v.low, v.high] for v in r.intervals.values()])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out")
    d.add_argument("--identify", action="store_true", help="also (3): ~1 min more")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = ap.parse_args()
    if args.cmd == "dump":
        out: dict = {}
        _simulate(out)
        _objective(out)
        if args.identify:
            _identify(out)
        np.savez(args.out, **out)
        print(f"{len(out)} arrays -> {args.out}")
        return 0
    a, b = np.load(args.a), np.load(args.b)
    missing = sorted(set(a) ^ set(b))
    bad = [k for k in a if k in b and a[k].tobytes() != b[k].tobytes()]
    print(f"{len(a)} / {len(b)} arrays; only in one: {len(missing)}; differing bytes: {len(bad)}")
    for k in (missing + bad)[:20]:
        print("  ", k)
    return 1 if missing or bad else 0


if __name__ == "__main__":
    sys.exit(main())
