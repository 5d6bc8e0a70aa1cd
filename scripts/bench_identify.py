"""Identification benchmark (issue 4): the paper's Fig. 3 and Fig. 5, speed, and J_E's bias.

1. **Fig. 3** — best cost vs evaluations for every method (RCQGA, QGA, GA, CMA-ES, DE, LSQ,
   random search) on the same noise-free 60-s ``large_curvature`` records (parameters typical of
   each fatigue level), several seeds, the paper's budget (45,090); a PNG and a table of
   parameter errors against the truth, evaluations, wall time and evaluations/s (medians).
2. **Speed** (issue 13) — per core (one numba thread, process CPU time, so that other jobs on a
   shared host do not count) and wall time, medians, with the host's load printed: the replay
   kernel in ns per candidate-step against the frozen pre-rewrite kernel
   (``tests/_replay_reference.py``) in the same run; RCQGA at the paper budget (45,090
   evaluations) on one 60-s 100-Hz record; least squares with 95 % profile intervals on
   weakly identified gentle-road records and on large-curvature records; the profile intervals
   alone; and the estimate for ``reproduce --scale paper`` (2,520 records) from these figures.
3. **Fig. 5** — recorded track vs the closed-loop replay with the identified parameters.
4. **J_E vs ML** — bias and spread of the ``"paper"`` and ``"ml"`` estimates on noisy records.

    .venv/bin/python scripts/bench_identify.py                      # everything (~10 min)
    .venv/bin/python scripts/bench_identify.py --only speed --repeats 5 --records 8
    .venv/bin/python scripts/bench_identify.py --seeds 1 --only fig3 --objective ml

Outputs go to ``bench_output/identify/`` (PNG, JSON); tables are printed as markdown.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from fatigue_sim import DriverParams, Road, VehicleParams, simulate
from fatigue_sim.fatigue import LEVELS, episode_top_speed, typical_params
from fatigue_sim.identification import ObjectiveConfig, ReplayObjective, identify, minimize
from fatigue_sim.identification.objective import check_bounds

CAR = VehicleParams()
METHODS = ("rcqga", "qga", "ga", "cmaes", "de", "lsq", "random")
BUDGET = 45_090
FAST = {"intervals": "none", "check_stability": False}


def _records(road: Road, noise: bool = False) -> dict[str, tuple]:
    umax = episode_top_speed(road, 60.0)
    out = {}
    for i, level in enumerate(LEVELS):
        p = typical_params(level, "large_curvature", CAR, umax)
        truth = DriverParams(p.Tp, p.Th, p.td, p.noise_std if noise else 0.0)
        out[level] = (simulate(road, CAR, truth, duration=60.0, seed=100 + i), truth)
    return out


def fig3(out: Path, seeds: int, objective: str, methods: tuple[str, ...]) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    road = Road.preset("large_curvature", seed=0)
    recs = _records(road)
    runs: dict[str, list[dict]] = {m: [] for m in methods}
    for level, (tr, truth) in recs.items():
        obj = ReplayObjective(tr, vehicle=CAR, config=ObjectiveConfig(kind=objective))
        obj(np.array([[1.0, 0.1, 0.2]] * 8))  # compile outside the timed region
        for m in methods:
            for s in range(seeds):
                r = identify(tr, vehicle=CAR, method=m, objective=objective,
                             budget=BUDGET, seed=s, **FAST)
                err = r.errors(truth)
                runs[m].append({"level": level, "seed": s, "cost": r.cost,
                                "n_evals": r.n_evals, "wall": r.wall_time,
                                "err": err, "curve": r.history["best_per_eval"]})
                print(f"fig3 {objective} {level} {m} seed {s}: cost {r.cost:.3e}, "
                      f"{r.n_evals} evals, {r.wall_time:.2f} s, errors "
                      + " ".join(f"{k} {100 * v:+.3f}%" for k, v in err.items()), flush=True)
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    grid = np.unique(np.geomspace(1, BUDGET, 300).astype(int))
    table = {}
    for m in methods:
        curves = []
        for run in runs[m]:
            c = run["curve"]
            v = np.full(grid.size, np.nan)
            ok = grid <= c.size
            v[ok] = c[grid[ok] - 1]
            v[~ok] = c[-1]
            curves.append(v)
        med = np.nanmedian(np.array(curves), axis=0)
        ax.loglog(grid, np.maximum(med, 1e-32), label=m)
        errs = np.array([[abs(r["err"][k]) for k in ("Tp", "Th", "td")] for r in runs[m]])
        walls = np.array([r["wall"] for r in runs[m]])
        nev = np.array([r["n_evals"] for r in runs[m]])
        table[m] = {"median_cost": float(np.median([r["cost"] for r in runs[m]])),
                    "median_abs_err_pct": (100 * np.median(errs, axis=0)).tolist(),
                    "max_abs_err_pct": (100 * np.max(errs, axis=0)).tolist(),
                    "median_evals": float(np.median(nev)), "median_wall_s": float(np.median(walls)),
                    "median_evals_per_s": float(np.median(nev / walls)), "runs": len(runs[m])}
    ax.set_xlabel("objective evaluations")
    ax.set_ylabel("best J_E" if objective == "paper" else "best NSSE of δ_sw")
    ax.set_title(f"Fig. 3 reproduction: {len(recs)} noise-free records × {seeds} seeds "
                 f"(median), objective {objective!r}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    png = out / f"fig3_{objective}.png"
    fig.savefig(png, dpi=130)
    plt.close(fig)
    print(f"\nFig. 3 ({objective}), median over {len(recs)} records × {seeds} seeds, budget "
          f"{BUDGET}:\n")
    print("| method | median cost | median abs error Tp / Th / td [%] | max abs error [%] | "
          "evaluations | wall [s] | evaluations/s |")
    print("|---|---|---|---|---|---|---|")
    for m, t in table.items():
        e, x = t["median_abs_err_pct"], t["max_abs_err_pct"]
        print(f"| {m} | {t['median_cost']:.2e} | {e[0]:.3f} / {e[1]:.3f} / {e[2]:.3f} | "
              f"{x[0]:.2f} / {x[1]:.2f} / {x[2]:.2f} | {t['median_evals']:.0f} | "
              f"{t['median_wall_s']:.2f} | {t['median_evals_per_s']:.0f} |")
    print(f"wrote {png}")
    return table


def _machine() -> dict:
    import numba

    la = os.getloadavg()
    from fatigue_sim.machine import cpu_model

    return {"cpu": cpu_model(), "cpus": os.cpu_count(), "numba_threads": numba.get_num_threads(),
            "load_avg_1_5_15": [round(v, 2) for v in la]}


def _timed(f, repeats: int) -> tuple[list[float], list[float], object]:
    """(CPU seconds, wall seconds, last result) of ``repeats`` calls of f."""
    cpu, wall, out = [], [], None
    for _ in range(repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        out = f()
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
    return cpu, wall, out


def _reference_kernel():
    """The frozen pre-rewrite replay kernel (tests/_replay_reference.py), or None."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "tests" / "_replay_reference.py"
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location("_replay_reference", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["_replay_reference"] = mod  # numba's cache re-imports it by name
    spec.loader.exec_module(mod)
    return mod


def _reference_cost(ref, obj):
    from fatigue_sim.drivers import FORMS

    def cost(X):
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=float)
        pr = obj._prep
        paper = obj.kind == "paper"
        if paper:
            PHI, GAM, CAY, DAY, RESTART = obj._vehicle_maps
        else:
            PHI, GAM, CAY, DAY = (np.zeros((1, 4, 4)), np.zeros((1, 1)), np.zeros((1, 1)),
                                  np.zeros(1))
            RESTART = np.zeros(1, dtype=np.int8)
        d = np.zeros((1, 1))
        SSE = np.empty((X.shape[0], 3))
        kern = ref.replay_kernel if X.shape[0] > 4 else ref.replay_kernel_serial
        kern(X, pr.ROFF, pr.PT, pr.Y, pr.YD, pr.YDD, pr.DSW, pr.G, pr.T1, pr.TY1, obj.dt,
             obj.preview.dtau, FORMS.index(obj.form), obj.blend, obj._mask_est, paper, RESTART,
             PHI, GAM, CAY, DAY, False, d, d, d, SSE)
        return obj.cost_from_sse(SSE)

    return cost


def _gentle_records(n: int) -> tuple[Road, list]:
    """The issue-9 spec: gentle road seed 11, its speed profile, truth (1.6, 0.12, 0.23), 0.6°."""
    road = Road.preset("gentle", seed=11)
    truth = DriverParams(1.6, 0.12, 0.23, math.radians(0.6))
    return road, [simulate(road, CAR, truth, duration=60.0, seed=s) for s in range(n)]


def _lc_records(n: int) -> tuple[Road, list]:
    """The coverage spec: large_curvature seed 0, truth (1.35, 0.15, 0.30), 1°."""
    road = Road.preset("large_curvature", seed=0)
    truth = DriverParams(1.35, 0.15, 0.30, math.radians(1.0))
    return road, [simulate(road, CAR, truth, duration=60.0, seed=s) for s in range(n)]


def _paper_estimate(n_records: int) -> dict:
    """CPU seconds per record of ``reproduce --scale paper``'s pipelines (RCQGA on J_E at the
    paper budget without intervals; the baseline on the ML objective with 95 % profile
    intervals), on ``n_records`` episodes per road kind of the paper campaign (repetition 0,
    spread over its cells), and the run's estimate from them."""
    import dataclasses
    import tempfile

    from fatigue_sim.campaign import PAPER
    from fatigue_sim.dataset import generate, load
    from fatigue_sim.reproduce.spec import BASELINE

    spec = dataclasses.replace(PAPER, name="paper_r1", repetitions=1)
    rows, per = [], {}
    print(f"\n| paper campaign, {n_records} records per road kind | RCQGA/J_E, paper budget, "
          f"CPU [s] | {BASELINE}/ML with profile intervals, CPU [s] |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        generate(spec, Path(tmp) / "ds", progress=False, workers=1)
        ds = load(Path(tmp) / "ds")
        warm = ds.episode(0)  # compile first: the figures are per record, not per process
        identify(warm, warm.road, warm.driver_vehicle, method="rcqga", objective="paper",
                 budget=180, intervals="none", check_stability=False)
        identify(warm, warm.road, warm.driver_vehicle, method=BASELINE, objective="ml",
                 budget=180, intervals="profile", check_stability=False)
        for kind in ("gentle", "large_curvature"):
            ids = ds.select(road_kind=kind)
            pick = ids[np.linspace(0, len(ids) - 1, n_records).round().astype(int)]
            rq, ml = [], []
            for e in pick:
                rec = ds.episode(int(e))
                c0 = time.process_time()
                identify(rec, rec.road, rec.driver_vehicle, method="rcqga", objective="paper",
                         seed=int(e), intervals="none", check_stability=False)
                rq.append(time.process_time() - c0)
                c0 = time.process_time()
                identify(rec, rec.road, rec.driver_vehicle, method=BASELINE, objective="ml",
                         seed=int(e), intervals="profile", check_stability=False)
                ml.append(time.process_time() - c0)
            per[kind] = float(np.mean(rq) + np.mean(ml))
            rows.append({"road_kind": kind, "episodes": pick.tolist(), "rcqga_paper_cpu_s": rq,
                         "baseline_ml_profile_cpu_s": ml})
            print(f"| {kind} | {np.median(rq):.2f} [mean {np.mean(rq):.2f}] | "
                  f"{np.median(ml):.2f} [mean {np.mean(ml):.2f}] |", flush=True)
    total_core_s = 1260 * per["gentle"] + 1260 * per["large_curvature"]
    eff = 1.2  # throughput of the two shared vCPUs relative to one (issue 13)
    print(f"\nreproduce --scale paper, identification alone (1,260 records of each kind; "
          f"means): {per['gentle']:.2f} + {per['large_curvature']:.2f} core-s per record -> "
          f"{total_core_s / 3600:.2f} core-hours; {total_core_s / eff / 60:.0f} min on two "
          f"vCPUs at {eff}x one core, {total_core_s / 2 / 60:.0f} min at 2x (the other stages "
          f"add Fig. 3, generation, tracking and the analysis); linear in cores on a cluster")
    return {"rows": rows, "core_s_per_record": per, "total_core_s": total_core_s,
            "minutes_at_1.2x": total_core_s / eff / 60, "minutes_at_2x": total_core_s / 120}


def speed(repeats: int, n_records: int, reference: bool) -> dict:
    import numba

    numba.set_num_threads(1)  # per-core figures
    res: dict = {"machine_before": _machine()}
    m = res["machine_before"]
    print(f"host: {m['cpu']}, {m['cpus']} CPUs, load average {m['load_avg_1_5_15']} (1/5/15 "
          f"min); one numba thread; CPU = process time (per core), wall = elapsed", flush=True)
    ref = _reference_kernel() if reference else None
    road = Road.preset("large_curvature", seed=0)
    tr = simulate(road, CAR, DriverParams(1.35, 0.15, 0.30, math.radians(1.0)), duration=60.0,
                  seed=1)
    rng = np.random.default_rng(0)

    # ---- the kernel ---------------------------------------------------------------------
    print("\n| kernel (60-s record, 6,000 steps) | new [ns/candidate-step] | old | ratio |")
    print("|---|---|---|---|")
    for kind in ("ml", "paper"):
        obj = ReplayObjective(tr, vehicle=CAR, config=ObjectiveConfig(kind=kind))
        b = check_bounds(None, obj)
        for P in (90, 1):
            X = b[:, 0] + rng.random((P, 3)) * (b[:, 1] - b[:, 0])
            paper = kind == "paper"
            f_new = lambda X=X, o=obj, pp=paper: o._run(X, mask=o._mask_est, paper=pp,  # noqa: E731
                                                        want_res=False)
            f_new()
            cpu, _, _ = _timed(f_new, 30)
            new = 1e9 * float(np.median(cpu)) / (P * obj.n_steps)
            row = {"new_ns": new}
            old_s = "-"
            if ref is not None:
                old_cost = _reference_cost(ref, obj)
                f_old = lambda X=X, c=old_cost: c(X)  # noqa: E731
                f_old()
                cpu_o, _, _ = _timed(f_old, 30)
                old = 1e9 * float(np.median(cpu_o)) / (P * obj.n_steps)
                row["old_ns"] = old
                old_s = f"{old:.2f} | {old / new:.2f}×"
            else:
                old_s = "- | -"
            res[f"kernel_{kind}_P{P}"] = row
            print(f"| {kind}, population {P} | {new:.2f} | {old_s} |", flush=True)
        if kind == "ml":
            x1 = np.array([[1.2, 0.11, 0.234]])
            obj.normal_equations(x1)
            cpu, _, _ = _timed(lambda o=obj, x=x1: o.normal_equations(x), 30)
            res["gauss_newton_P1_us"] = 1e6 * float(np.median(cpu))
            print(f"| ml, one point with its forward-mode Jacobian (normal equations) | "
                  f"{1e9 * float(np.median(cpu)) / obj.n_steps:.2f} | "
                  f"(central differences: 7 replays) | |", flush=True)

    # ---- RCQGA at the paper budget -----------------------------------------------------------
    print("\n| RCQGA, 45,090 evaluations, one 60-s record | CPU [s] (per core) | wall [s] | "
          "replayed (repeats served from the previous generation) | old kernel CPU [s] |")
    print("|---|---|---|---|---|")
    for kind in ("ml", "paper"):
        obj = ReplayObjective(tr, vehicle=CAR, config=ObjectiveConfig(kind=kind))
        b = check_bounds(None, obj)
        obj(np.array([[1.0, 0.1, 0.2]] * 8))
        minimize(obj, b, "rcqga", rng=0)  # untimed: compiles RCQGA's own kernels
        obj.n_replayed = 0
        cpu, wall, r = _timed(lambda o=obj, bb=b: minimize(o, bb, "rcqga", rng=0), repeats)
        assert r.nfev == BUDGET
        replayed = obj.n_replayed // repeats
        row = {"cpu_s": cpu, "wall_s": wall, "median_cpu_s": float(np.median(cpu)),
               "median_wall_s": float(np.median(wall)), "replayed": replayed}
        old_s = "-"
        if ref is not None:
            cost = _reference_cost(ref, obj)
            cost(np.array([[1.0, 0.1, 0.2]] * 8))
            cpu_o, _, r_o = _timed(lambda c=cost, bb=b: minimize(c, bb, "rcqga", rng=0), 1)
            row["old_cpu_s"] = cpu_o[0]
            row["same_result_as_old_kernel"] = bool(np.array_equal(r_o.x, r.x)
                                                    and r_o.fun == r.fun)
            old_s = f"{cpu_o[0]:.2f} (same result: {row['same_result_as_old_kernel']})"
        res[f"rcqga_{kind}"] = row
        print(f"| {kind} | {np.median(cpu):.2f} | {np.median(wall):.2f} | {replayed:,} | "
              f"{old_s} |", flush=True)

    # ---- least squares with intervals, and the intervals alone -----------------------------
    print("\n| per record (60 s), median [mean; max] | LSQ + intervals CPU [s] | LSQ alone | "
          "intervals of RCQGA's estimate | interval evaluations | flagged |")
    print("|---|---|---|---|---|---|")
    for label, (rd, recs) in (("gentle (issue 9 spec)", _gentle_records(n_records)),
                              ("large_curvature (coverage spec)", _lc_records(n_records))):
        tot, lsq, ivs, nev, flagged = [], [], [], [], 0
        # untimed: the first call compiles the Jacobian and interval kernels (seconds), which
        # is per process, not per record
        identify(recs[0], rd, CAR, method="lsq", seed=0, check_stability=False)
        for i, rec in enumerate(recs):
            c0 = time.process_time()
            r = identify(rec, rd, CAR, method="lsq", seed=i, check_stability=False)
            tot.append(time.process_time() - c0)
            nev.append(r.n_evals_intervals)
            flagged += bool(r.info.get("interval_flags"))
            c0 = time.process_time()
            identify(rec, rd, CAR, method="lsq", seed=i, check_stability=False,
                     intervals="none")
            lsq.append(time.process_time() - c0)
            # the intervals of an RCQGA run: the same stage, from RCQGA's estimate
            rq = identify(rec, rd, CAR, method="rcqga", seed=i, check_stability=False,
                          intervals="none")
            from fatigue_sim.identification.uncertainty import ml_refine, profile_intervals

            obj = rq.objective_function
            c0 = time.process_time()
            x_ml, rss, _ = ml_refine(obj, rq.x, rq.bounds)
            profile_intervals(obj, x_ml, rq.bounds, rss_min=rss,
                              rng=np.random.default_rng(i))
            ivs.append(time.process_time() - c0)

        def st(v):
            return f"{np.median(v):.2f} [{np.mean(v):.2f}; {np.max(v):.2f}]"

        key = label.split()[0]
        res[f"lsq_{key}"] = {"lsq_with_intervals_cpu_s": tot, "lsq_cpu_s": lsq,
                            "intervals_cpu_s": ivs, "interval_evals": nev, "flagged": flagged}
        print(f"| {label}, {len(recs)} records | {st(tot)} | {st(lsq)} | {st(ivs)} | "
              f"{int(np.median(nev)):,} | {flagged}/{len(recs)} |", flush=True)

    # ---- reproduce --scale paper -------------------------------------------------------------
    # its two pipelines per record, on episodes of the paper campaign itself (one repetition:
    # every profile, level, vehicle and road kind), as stage_identify runs them
    res["reproduce_paper_estimate"] = _paper_estimate(n_records)
    res["machine_after"] = _machine()
    print(f"load average after: {res['machine_after']['load_avg_1_5_15']}")
    return res


def fig5(out: Path) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    road = Road.preset("paper", seed=0)
    umax = episode_top_speed(road, 80.0)
    p = typical_params("moderate", "gentle", CAR, umax)
    truth = DriverParams(p.Tp, p.Th, p.td, p.noise_std)
    tr = simulate(road, CAR, truth, duration=80.0, seed=5)
    r = identify(tr, vehicle=CAR, method="rcqga", polish=True, seed=0, check_stability=True)
    cl = r.closed_loop()
    fig = plt.figure(figsize=(11, 6.4))
    ax_xy = fig.add_subplot(2, 1, 1)
    ax_y = fig.add_subplot(2, 2, 3)
    ax_z = fig.add_subplot(2, 2, 4)
    s = np.linspace(0, float(tr.s[-1]) + 20, 2000)
    cx, cy = road.position(s)
    ax_xy.plot(cx, cy, ":", color="0.4", label="road centreline")
    ax_xy.plot(tr.X, tr.Y, "-", color="C0", lw=1.5, label="recorded track")
    ax_xy.plot(cl.X, cl.Y, "--", color="C3", lw=1.2, label="closed-loop replay, identified")
    ax_xy.set_aspect("equal")
    ax_xy.set_title(f"Fig. 5 reproduction ({road.name}, moderate fatigue, 80 s; X, Y in m)")
    ax_xy.legend(loc="best", fontsize=8)
    for ax, sl in ((ax_y, slice(None)), (ax_z, None)):
        if sl is None:
            k = int(np.argmax(np.abs(tr.y)))
            sl = slice(max(0, k - 300), k + 300)
            ax.set_title("zoom: the largest offset")
        else:
            ax.set_title("lateral offset from the centreline")
        ax.axhline(0.0, color="0.4", ls=":", lw=1)
        ax.plot(tr.t[sl], 100 * tr.y[sl], "-", color="C0", lw=1.2, label="recorded")
        ax.plot(cl.t[sl], 100 * cl.y[sl], "--", color="C3", lw=1.2, label="replay")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("y [cm]")
    ax_y.legend(fontsize=8)
    fig.tight_layout()
    png = out / "fig5.png"
    fig.savefig(png, dpi=130)
    plt.close(fig)
    rms_track = float(np.sqrt(np.mean((cl.y - tr.y) ** 2)))
    print(f"\nFig. 5: truth {truth.Tp:.3f}/{truth.Th:.3f}/{truth.td:.3f}, identified "
          f"{r.params['Tp']:.3f}/{r.params['Th']:.3f}/{r.params['td']:.3f}; RMS of the "
          f"recorded offset {100 * np.sqrt(np.mean(tr.y**2)):.1f} cm, RMS recorded − replay "
          f"{100 * rms_track:.1f} cm (the replay is noise-free; the record is not); wrote {png}")
    return {"truth": truth.to_dict(), "identified": r.params, "rms_replay_error_m": rms_track,
            "fit": r.fit, "stability": r.stability}


def bias(trials: int) -> dict:
    road = Road.preset("large_curvature", seed=0)
    truth = DriverParams(1.35, 0.15, 0.30, math.radians(1.0))
    trajs = simulate(road, CAR, [truth] * trials, duration=60.0, seed=list(range(trials)))
    est = {"ml": [], "paper": []}
    for i, tr in enumerate(trajs):
        for kind in est:
            r = identify(tr, vehicle=CAR, method="lsq", objective=kind, seed=i, **FAST)
            est[kind].append([r.params["Tp"], r.params["Th"], r.params["td"]])
    res = {}
    print(f"\nbias and spread over {trials} noisy records (truth 1.35/0.15/0.30 s, 1° noise, "
          f"large_curvature seed 0, 60 s), least squares:\n")
    print("| objective | bias Tp / Th / td [ms] | sd Tp / Th / td [ms] | RMSE Tp / Th / td [ms] |")
    print("|---|---|---|---|")
    t = np.array([truth.Tp, truth.Th, truth.td])
    for kind, v in est.items():
        a = np.array(v)
        b = 1e3 * (a.mean(axis=0) - t)
        sd = 1e3 * a.std(axis=0, ddof=1)
        rmse = 1e3 * np.sqrt(np.mean((a - t) ** 2, axis=0))
        res[kind] = {"bias_ms": b.tolist(), "sd_ms": sd.tolist(), "rmse_ms": rmse.tolist()}
        print(f"| {kind} | {b[0]:+.1f} / {b[1]:+.1f} / {b[2]:+.1f} | {sd[0]:.1f} / {sd[1]:.1f} / "
              f"{sd[2]:.1f} | {rmse[0]:.1f} / {rmse[1]:.1f} / {rmse[2]:.1f} |")
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("fig3", "speed", "fig5", "bias"), action="append")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--objective", default="paper", choices=("ml", "paper"))
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--records", type=int, default=8,
                    help="records per kind for the least-squares and interval rows")
    ap.add_argument("--no-reference", action="store_true",
                    help="skip the frozen pre-rewrite kernel (tests/_replay_reference.py)")
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--out", default="bench_output/identify")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    parts = args.only or ["speed", "fig3", "fig5", "bias"]
    results: dict = {}
    if "speed" in parts:
        results["speed"] = speed(args.repeats, args.records, not args.no_reference)
    if "fig3" in parts:
        results[f"fig3_{args.objective}"] = fig3(out, args.seeds, args.objective,
                                                 tuple(args.methods.split(",")))
    if "fig5" in parts:
        results["fig5"] = fig5(out)
    if "bias" in parts:
        results["bias"] = bias(args.trials)
    path = out / f"results_{'_'.join(parts)}.json"
    path.write_text(json.dumps(results, indent=1, default=float))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
