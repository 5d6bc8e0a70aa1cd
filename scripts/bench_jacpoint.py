"""Single-point Jacobian replay (``ReplayObjective.normal_equations_point``): collect, check, time.

    # record every normal_equations_point call of the ML/CMA-ES profile-interval pipeline on
    # gentle and large-curvature episodes of the paper campaign (points and outputs)
    PYTHONPATH=OLD python scripts/bench_jacpoint.py collect old.npz --gentle 3 --large 2
    # the same with the new code, then: every recorded point of old.npz evaluated again on the
    # new code, and both call sequences, compared byte for byte
    PYTHONPATH=NEW python scripts/bench_jacpoint.py check old.npz new.npz
    # ns per sample: the general serial kernel and normal_equations_point, interleaved A/B
    PYTHONPATH=NEW python scripts/bench_jacpoint.py bench old.npz --rounds 15

The dataset defaults to the paper campaign's (read-only).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

DATASET = "/work/paper_run2/reproduce_paper/dataset"


def _episodes(path: str, n_gentle: int, n_large: int) -> list[tuple[str, int]]:
    from fatigue_sim.dataset import load

    ds = load(path)
    out = []
    for kind, n in (("gentle", n_gentle), ("large_curvature", n_large)):
        ids = np.asarray(ds.select(road_kind=kind))
        out += [(kind, int(i)) for i in ids[:n]]
    return out


def _run(path: str, eps: list[tuple[str, int]]) -> dict[str, np.ndarray]:
    """identify(..., cmaes, ml, profile) on each episode, every normal_equations_point call
    (its point and its outputs) recorded."""
    from fatigue_sim.dataset import load
    from fatigue_sim.identification import identify
    from fatigue_sim.identification.objective import ReplayObjective

    ds = load(path)
    orig = ReplayObjective.normal_equations_point
    log: list[tuple[np.ndarray, float, np.ndarray, np.ndarray]] = []

    def spy(self, x):
        f, g, A = orig(self, x)
        log.append((np.array(x, dtype=float), f, g.copy(), A.copy()))
        return f, g, A

    out: dict[str, np.ndarray] = {}
    ReplayObjective.normal_equations_point = spy
    try:
        for kind, i in eps:
            rec = ds.episode(i)
            log.clear()
            t0 = time.perf_counter()
            res = identify(rec, rec.road, rec.driver_vehicle, method="cmaes", objective="ml",
                           intervals="profile")
            dt = time.perf_counter() - t0
            key = f"{kind}_{i}"
            out[f"{key}.x"] = np.array([p[0] for p in log]).reshape(-1, 3)
            out[f"{key}.f"] = np.array([p[1] for p in log])
            out[f"{key}.g"] = np.array([p[2] for p in log]).reshape(-1, 3)
            out[f"{key}.A"] = np.array([p[3] for p in log]).reshape(-1, 3, 3)
            out[f"{key}.res_x"] = np.asarray(res.x, dtype=float)
            ivs = getattr(res, "intervals", None) or {}
            for name, iv in (ivs.items() if isinstance(ivs, dict) else []):
                out[f"{key}.iv.{name}"] = np.array([iv.low, iv.high], dtype=float)
            print(f"{key}: {len(log)} calls, identify {dt:.2f} s, x = {res.x}", flush=True)
    finally:
        ReplayObjective.normal_equations_point = orig
    return out


def _objective(path: str, key: str):
    from fatigue_sim.dataset import load
    from fatigue_sim.identification import IdentifyOptions
    from fatigue_sim.identification.identify import _prepare

    ds = load(path)
    rec = ds.episode(int(key.rsplit("_", 1)[1]))
    setup = _prepare(rec, rec.road, rec.driver_vehicle, "cmaes", "ml", None, 0,
                     IdentifyOptions(), rec.driver_vehicle, None)
    return setup.objective


def _keys(d) -> list[str]:
    return sorted({k.rsplit(".", 1)[0] for k in d if k.endswith(".x") and ".iv." not in k})


def _time_calls(obj, X, rounds):
    """Per-call times [ns] (rounds, P) of main's normal_equations_point path and of this
    one's, interleaved call by call."""
    from fatigue_sim.identification import _replay

    obj.normal_equations_point(X[0])  # compile / buffers
    XB = np.empty((1, 3))
    args = obj._jacobian_args(XB, np.empty((1, 3, 10)), np.empty((1, 3)), obj._dummy4,
                              paper=False, want_res=False, parallel=False)
    kernel = _replay.jacobian_kernel_serial
    kernel(*args)
    NE, SSE = args[-2], args[-1]
    iu = np.array([[4, 5, 6], [5, 7, 8], [6, 8, 9]])
    lo, hi = obj._dom_lo, obj._dom_hi

    def main_point(x):
        # normal_equations_point of main at b692d89: the general kernel on 21 arguments
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        if not (lo[0] <= x0 <= hi[0] and lo[1] <= x1 <= hi[1] and lo[2] <= x2 <= hi[2]):
            raise ValueError("outside the domain")
        XB[0, 0] = x0
        XB[0, 1] = x1
        XB[0, 2] = x2
        kernel(*args)
        ne = NE[0, 0]
        return float(SSE[0, 0]), ne[1:4].copy(), ne[iu]

    clock = time.perf_counter_ns
    ta = np.empty((rounds, X.shape[0]))
    tb = np.empty((rounds, X.shape[0]))
    point = obj.normal_equations_point
    for rd in range(rounds):
        for i, x in enumerate(X):  # interleaved call by call: A, B, A, B, ...
            t0 = clock()
            main_point(x)
            t1 = clock()
            point(x)
            t2 = clock()
            ta[rd, i] = t1 - t0
            tb[rd, i] = t2 - t1
    return ta, tb


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("collect", "check", "bench"))
    ap.add_argument("files", nargs="+")
    ap.add_argument("--dataset", default=DATASET)
    ap.add_argument("--gentle", type=int, default=3)
    ap.add_argument("--large", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--points", type=int, default=400)
    a = ap.parse_args()
    if a.mode == "collect":
        out = _run(a.dataset, _episodes(a.dataset, a.gentle, a.large))
        np.savez(a.files[0], **out)
        return
    old = np.load(a.files[0])
    if a.mode == "check":
        keys = _keys(old)
        eps = [(k.rsplit("_", 1)[0], int(k.rsplit("_", 1)[1])) for k in keys]
        new = _run(a.dataset, eps)
        np.savez(a.files[1], **new)
        bad = [k for k in old.files if k not in new or old[k].tobytes() != new[k].tobytes()]
        n_pts = 0
        n_bad = 0
        for key in keys:
            obj = _objective(a.dataset, key)
            X, F, G, A = (old[f"{key}.{s}"] for s in "xfgA")
            for i in range(X.shape[0]):
                f, g, M = obj.normal_equations_point(X[i])
                n_pts += 1
                if (np.float64(f).tobytes() != F[i].tobytes() or g.tobytes() != G[i].tobytes()
                        or M.tobytes() != A[i].tobytes()):
                    n_bad += 1
            # and the general (P > 1) path on the same points: the same numbers
            if X.shape[0]:
                rss, g2, A2 = obj.normal_equations(X)
                if (rss.tobytes() != F.tobytes() or g2.tobytes() != G.tobytes()
                        or A2.tobytes() != A.tobytes()):
                    bad.append(f"{key}: normal_equations(P = {X.shape[0]})")
        print(f"{len(old.files)} arrays compared, {len(bad)} differ: {bad}")
        print(f"{n_pts} recorded points re-evaluated, {n_bad} differ")
        raise SystemExit(1 if bad or n_bad else 0)
    # bench
    for key in _keys(old):
        X = old[f"{key}.x"]
        if not X.shape[0]:
            continue
        X = X[np.linspace(0, X.shape[0] - 1, min(a.points, X.shape[0])).astype(int)]
        obj = _objective(a.dataset, key)
        n = obj.n_steps
        ta, tb = _time_calls(obj, X, a.rounds)
        ma = np.median(ta) * 1e-9
        mb = np.median(tb) * 1e-9
        print(f"{key}: {n} samples, {X.shape[0]} points x {a.rounds} rounds; before "
              f"{ma * 1e6:.1f} us/call ({ma / n * 1e9:.2f} ns/sample, fastest "
              f"{ta.min() * 1e-3:.1f} us); after {mb * 1e6:.1f} us/call "
              f"({mb / n * 1e9:.2f} ns/sample, fastest {tb.min() * 1e-3:.1f} us); "
              f"median of per-pair ratios {np.median(ta / tb):.2f}", flush=True)

if __name__ == "__main__":
    main()
