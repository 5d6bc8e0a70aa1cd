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
    from fatigue_sim.identification import _replay
    for key in _keys(old):
        X = old[f"{key}.x"]
        if not X.shape[0]:
            continue
        X = X[np.linspace(0, X.shape[0] - 1, min(a.points, X.shape[0])).astype(int)]
        obj = _objective(a.dataset, key)
        n = obj.n_steps
        obj.normal_equations_point(X[0])  # compile / buffers
        XB = np.empty((1, 3))
        args = obj._jacobian_args(XB, np.empty((1, 3, 10)), np.empty((1, 3)), obj._dummy4,
                                  paper=False, want_res=False, parallel=False)
        kernel = _replay.jacobian_kernel_serial
        kernel(*args)

        def general():
            for x in X:
                XB[0] = x
                kernel(*args)

        def point():
            for x in X:
                obj.normal_equations_point(x)

        ta, tb = [], []
        for _ in range(a.rounds):
            t0 = time.perf_counter()
            general()
            ta.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            point()
            tb.append(time.perf_counter() - t0)
        ma = np.median(ta) / X.shape[0]
        mb = np.median(tb) / X.shape[0]
        print(f"{key}: {n} samples; general kernel {ma * 1e6:.1f} us/call "
              f"({ma / n * 1e9:.2f} ns/sample); normal_equations_point {mb * 1e6:.1f} us/call "
              f"({mb / n * 1e9:.2f} ns/sample); ratio {ma / mb:.2f}", flush=True)


if __name__ == "__main__":
    main()
