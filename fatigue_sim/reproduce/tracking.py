"""The reproduce report's tracking section (issue 12): fatigue that sets in during a drive.

The paper holds fatigue fixed within a record. This section tests the package's answer to the
question it leaves open — can the onset be seen in the driving data? — against a known truth:
drives of the drift campaign's law (:func:`fatigue_sim.campaign.drift.drift_driver`: the
"none" level turning "moderate" at a drawn time and rate, lapses growing with fatigue, mixed
roads), tracked with :func:`fatigue_sim.tracking.track`, and scored:

* **tracking RMSE per parameter vs window length** on the onset drives (truth at the window
  centre; identifiable windows and all windows), with a bootstrap 95 % CI over windows that do
  not overlap (every ⌈W/Δ⌉-th window, so the resampled errors are about independent);
* **onset detection**: the share of onset drives with an alarm after the baseline
  (Clopper–Pearson 95 % CI), the delay of the first alarm after the transition centre and the
  share of the change reached by then (median, bootstrap CI over drives);
* **false alarms per monitored hour on drift-free drives** at the nominal rate, and at higher
  nominal rates re-tested on the same window estimates (exact Poisson 95 % CIs);
* **lapse precision and recall**, pooled over every drive (Clopper–Pearson 95 % CIs; lapses
  after a crash are not counted).

Sizes (:data:`SETTINGS`): ``quick`` keeps the section to ~20 s; ``paper`` is the full check
(several minutes). Custom specs skip the section (its settings are not part of the spec). The
result is kept in ``<out>/tracking/section.json`` (with the figure) and reused when the
settings match, as every stage of a reproduction.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._storage import json_bytes, write_atomic
from .._version import __version__

__all__ = ["SETTINGS", "WARM_UP", "DriveTask", "TrackingSection", "TrackingSettings",
           "run_drive", "run_tracking", "tracking_section", "warm_up_tracking"]


@dataclass(frozen=True)
class TrackingSettings:
    """Size of the tracking section.

    ``onset_drives`` and ``null_drives`` drives of ``minutes`` each (onset centre uniform on
    ``onset`` × duration, 10–90 % width log-uniform on ``width`` [s]); windows of ``window`` s
    every ``step`` s after a ``baseline``; the RMSE sweep over ``windows`` on the onset drives;
    re-tested nominal false-alarm rates ``retest_rates``.
    """

    onset_drives: int = 2
    null_drives: int = 2
    minutes: float = 12.0
    onset: tuple[float, float] = (0.55, 0.7)
    width: tuple[float, float] = (60.0, 300.0)
    window: float = 60.0
    step: float = 10.0
    baseline: float = 180.0
    windows: tuple[float, ...] = (30.0, 60.0)
    false_alarm_rate: float = 0.1
    retest_rates: tuple[float, ...] = (1.0, 5.0)
    calibration_hours: float = 300.0
    n_boot: int = 1000
    seed: int = 12

    def to_dict(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


SETTINGS: dict[str, TrackingSettings] = {
    "quick": TrackingSettings(),
    "paper": TrackingSettings(onset_drives=8, null_drives=8, minutes=60.0, onset=(0.4, 0.7),
                              width=(300.0, 1800.0), baseline=600.0,
                              windows=(30.0, 60.0, 120.0), retest_rates=(0.5, 1.0, 2.0, 5.0),
                              calibration_hours=1000.0),
}
"""Tracking settings per built-in scale."""


@dataclass
class TrackingSection:
    """The section's tables (pandas), markdown lines, figures and wall time."""

    tables: dict[str, Any]
    markdown: list[str]
    figures: dict[str, Path]
    seconds: float
    data: dict[str, Any]


# ------------------------------------------------------------------------------------------
# statistics
# ------------------------------------------------------------------------------------------
def _cp(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper–Pearson interval of a binomial proportion (NaN, NaN when n = 0)."""
    import scipy.stats

    if n == 0:
        return (math.nan, math.nan)
    a = 1 - level
    lo = 0.0 if k == 0 else float(scipy.stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(scipy.stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return (lo, hi)


MIN_BOOT = 5
"""Fewest units (drives, windows) a bootstrap CI is given for: below it the percentile
bootstrap is little more than the range of the values."""


def _boot(x: np.ndarray, stat: Any, n_boot: int, rng: np.random.Generator
          ) -> tuple[float, float]:
    """Percentile bootstrap 95 % CI of ``stat`` over the rows of ``x`` (NaN below MIN_BOOT)."""
    x = np.asarray(x, dtype=float)
    if x.shape[0] < MIN_BOOT:
        return (math.nan, math.nan)
    idx = rng.integers(0, x.shape[0], size=(n_boot, x.shape[0]))
    vals = np.array([stat(x[i]) for i in idx])
    return (float(np.quantile(vals, 0.025)), float(np.quantile(vals, 0.975)))


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


# ------------------------------------------------------------------------------------------
# the drives
# ------------------------------------------------------------------------------------------
def _campaign(s: TrackingSettings) -> Any:
    from ..campaign import CampaignSpec, DriftSpec
    from ..campaign.drift import MIXED

    return CampaignSpec(name="reproduce-tracking", seed=s.seed, profiles=("average",),
                        levels=("none", "moderate"), vehicles=("default",),
                        road_kinds=(MIXED,), repetitions=max(s.onset_drives, s.null_drives),
                        duration=s.minutes * 60.0, episodes_per_part=1,
                        drift=DriftSpec(onset=s.onset, width=s.width))


@dataclass(frozen=True)
class DriveTask:
    """One drive of the section: simulated, tracked and scored in a worker (picklable).

    ``index`` is the drive's position in the section (the order results are gathered in),
    ``spawn_key`` its seed key in the campaign of :func:`_campaign` (``settings``);
    ``pin_threads`` makes the task pin numba to one thread itself (Dask workers).
    """

    settings: TrackingSettings
    index: int
    kind: str  # "onset" or "drift-free"
    repetition: int
    spawn_key: tuple[int, ...]
    pin_threads: bool = False


def _drive_tasks(s: TrackingSettings) -> list[DriveTask]:
    """The drives of ``s`` in the campaign plan's order: ``onset_drives`` of the ``moderate``
    level and ``null_drives`` of the ``none`` level."""
    spec = _campaign(s)
    plan = spec.plan()
    out = []
    for i in range(len(plan)):
        lev = spec.levels[plan.level[i]]
        r = int(plan.repetition[i])
        if r >= (s.onset_drives if lev == "moderate" else s.null_drives):
            continue
        out.append(DriveTask(s, len(out), "onset" if lev == "moderate" else "drift-free", r,
                             tuple(int(k) for k in plan.spawn_key[i])))
    return out


def _simulate_drive(spec: Any, t: DriveTask) -> tuple[Any, float, float]:
    """(trajectory, onset [s], rate [1/s]) of one drive, simulated with the drift law."""
    from ..campaign.drift import drift_driver, episode_onset, make_drift_road
    from ..simulate_drift import simulate_drifting

    road = make_drift_road(spec, spec.roads.road_seed(t.repetition))
    tr = simulate_drifting(road, spec.vehicles[0], drift_driver(spec, t.spawn_key),
                           duration=spec.duration, dt=spec.dt,
                           seed=spec.episode_seed(t.spawn_key))
    onset, rate = episode_onset(spec, t.spawn_key)
    return tr, onset, rate


def _reachable_lapses(tr: Any) -> np.ndarray:
    ev = np.asarray(tr.extras["lapse_events"], dtype=float).reshape(-1, 2)
    if tr.diverged:
        ev = ev[ev[:, 0] < tr.diverged_at * tr.dt]
    return ev


# ------------------------------------------------------------------------------------------
# the section
# ------------------------------------------------------------------------------------------
def run_drive(task: DriveTask) -> dict[str, Any]:
    """Simulate, track and score one drive (the per-drive work of :func:`run_tracking`).

    Every :func:`fatigue_sim.tracking.track` call of the drive (the RMSE sweep's windows on an
    onset drive, the section's window), the lapse matching and the false-alarm re-tests run
    here; nothing is drawn from the section's bootstrap generator, so the result does not
    depend on where or in which order the drives run.

    Returns
    -------
    dict
        ``row`` (the drive's row of the section), ``errors`` / ``errors_all`` (estimate −
        truth at the window centre per window length and quantity, identifiable and all
        non-overlapping windows), ``ident`` (identifiable share per window length),
        ``lapses`` (tp, fp, fn or None), ``false_alarms`` (alarms per nominal rate, drift-free
        drives, or None) and ``result`` (the section window's TrackingResult of an onset drive,
        for the figure, or None).
    """
    if task.pin_threads:
        import numba

        numba.set_num_threads(1)
    import scipy.special

    from ..lapse_detection import match_events
    from ..tracking import QUANTITIES, track

    s = task.settings
    spec = _campaign(s)
    tr, onset_t, rate = _simulate_drive(spec, task)
    onset = task.kind == "onset"
    common = {"step": s.step, "baseline": s.baseline, "calibration_hours": s.calibration_hours,
              "false_alarm_rate": s.false_alarm_rate, "n_boot": 0}
    errors: dict[float, dict[str, list[float]]] = {}
    errors_all: dict[float, dict[str, list[float]]] = {}
    ident: dict[float, float] = {}
    row = {"drive": f"{task.kind} {task.repetition}", "kind": task.kind,
           "onset_true": onset_t if onset else None,
           "width_true": 2 * math.log(9) / rate if onset else None,
           "crashed": bool(tr.diverged), "error": None}
    out: dict[str, Any] = {"row": row, "errors": errors, "errors_all": errors_all,
                           "ident": ident, "lapses": None, "false_alarms": None,
                           "result": None}
    windows = (s.windows if onset else ()) + (s.window,)
    main = None
    for W in dict.fromkeys(windows):
        try:
            res = track(tr, window=W, seed=s.seed, **common)
        except ValueError as exc:  # e.g. a crash during the baseline
            row["error"] = str(exc).splitlines()[0][:200]
            break
        if W == s.window:
            main = res
        if onset and W in s.windows:
            thin = slice(None, None, max(1, math.ceil(W / s.step)))
            errors[W], errors_all[W] = {}, {}
            for i, q in enumerate(QUANTITIES):
                e = (res.estimate[:, i] - res.truth_at(q, "centre"))[thin]
                errors_all[W][q] = e.tolist()
                errors[W][q] = e[res.identifiable[thin]].tolist()
            ident[W] = float(np.mean(res.identifiable))
    if main is None:
        return out
    m = match_events(_reachable_lapses(tr), main.lapses.events)
    out["lapses"] = {k: m[k] for k in ("tp", "fp", "fn")}
    row.update({"lapses_true": m["tp"] + m["fn"], "lapses_found": m["tp"],
                "lapses_false": m["fp"], "alarms": len(main.alarms),
                "detected": main.onset.detected, "alarm_time": main.onset.alarm_time,
                "monitored_h": (main.n_windows - main.n_baseline) * s.step / 3600.0})
    if onset and main.onset.detected:
        row["delay"] = main.onset.alarm_time - onset_t
        row["change_at_alarm"] = float(scipy.special.expit(
            rate * (main.onset.alarm_time - onset_t)))
        row["onset_fit"] = main.onset.onset
    if not onset:
        out["false_alarms"] = {
            r: len((main if r == s.false_alarm_rate else
                    main.retest(false_alarm_rate=r, n_boot=0)).alarms)
            for r in (s.false_alarm_rate, *s.retest_rates)}
    else:
        out["result"] = main
    return out


WARM_UP = TrackingSettings(onset_drives=1, null_drives=1, minutes=1.5, onset=(0.5, 0.6),
                           width=(20.0, 30.0), window=10.0, step=5.0, baseline=30.0,
                           windows=(10.0,), retest_rates=(5.0,), calibration_hours=1.0,
                           n_boot=0, seed=0)
"""A tiny section whose drives run every kernel of :func:`run_drive` (the drift closed loop,
the window replays and their Jacobians, the CUSUM calibration) with the argument types of the
real sections: :func:`warm_up_tracking` compiles them."""


def warm_up_tracking() -> float:
    """Compile (or load from numba's cache) the kernels of the tracking section's drives, in
    this process, by running the drives of :data:`WARM_UP`. Returns the seconds spent."""
    t0 = time.perf_counter()
    for t in _drive_tasks(WARM_UP):
        run_drive(t)
    return time.perf_counter() - t0


def run_tracking(s: TrackingSettings, figure: Path | None = None, progress: bool = False, *,
                 executor: Any = None, workers: int | None = None,
                 scheduler: str | None = None) -> dict[str, Any]:
    """Simulate, track and score the drives of ``s``; returns plain (JSON-ready) results.

    The drives (:func:`run_drive`) run on ``executor`` (as for :func:`fatigue_sim.dataset.
    generate`: local processes by default, ``"inline"``, ``"dask"``; ``workers=1`` runs them
    in this process); their results are gathered in drive order and scored here, the bootstrap
    and the figure included, so the result does not depend on the executor (bit for bit).
    """
    from ..executors import open_executor, run_windowed
    from ..tracking import QUANTITIES

    t0 = time.perf_counter()
    rng = np.random.default_rng(s.seed)
    tasks = _drive_tasks(s)
    rows, errors = [], {W: {q: [] for q in QUANTITIES} for W in s.windows}
    errors_all = {W: {q: [] for q in QUANTITIES} for W in s.windows}
    ident = {W: [] for W in s.windows}
    lap = {"tp": 0, "fp": 0, "fn": 0}
    fa = {r: 0 for r in (s.false_alarm_rate, *s.retest_rates)}
    hours = 0.0
    plotted = False
    done: dict[int, dict[str, Any]] = {}

    def gather(d: dict[str, Any]) -> None:
        """Add one drive's result to the section (called in drive order)."""
        nonlocal hours, plotted
        row = d["row"]
        for W, per_q in d["errors"].items():
            for q, e in per_q.items():
                errors[W][q].extend(e)
                errors_all[W][q].extend(d["errors_all"][W][q])
            ident[W].append(d["ident"][W])
        if d["lapses"] is not None:
            for k in lap:
                lap[k] += d["lapses"][k]
        if d["false_alarms"] is not None:
            hours += row["monitored_h"]
            for r, n in d["false_alarms"].items():
                fa[r] += n
        if d["result"] is not None and figure is not None and not plotted:
            d["result"].plot(figure, title=f"tracking an onset drive ({s.minutes:g} min, "
                                           f"{s.window:g}-s windows every {s.step:g} s)")
            plotted = True
        rows.append(row)
        if progress:
            import sys

            print(f"tracking: {row['drive']} done", file=sys.stderr, flush=True)

    def on_result(task: DriveTask, d: dict[str, Any]) -> None:
        done[task.index] = d
        while len(rows) in done:  # in drive order, as soon as the next one is in
            gather(done.pop(len(rows)))

    with open_executor(executor, workers, scheduler, max_tasks=len(tasks)) as handle:
        jobs = (dataclasses.replace(t, pin_threads=True) if handle.pin_in_task else t
                for t in tasks)
        run_windowed(handle, run_drive, jobs, on_result)
    assert len(rows) == len(tasks) and not done

    # ---- scores -------------------------------------------------------------------------
    from ..changepoint import poisson_rate_ci

    rmse = []
    for W in s.windows:
        for q in QUANTITIES:
            for sel, errs in (("identifiable", errors[W][q]), ("all", errors_all[W][q])):
                e = np.asarray(errs)
                ci = _boot(e[:, None], lambda x: _rmse(x[:, 0]), s.n_boot, rng) \
                    if e.size else (math.nan, math.nan)
                rmse.append({"window_s": W, "quantity": q, "windows": sel, "n": int(e.size),
                             "rmse": _rmse(e) if e.size else math.nan, "ci_low": ci[0],
                             "ci_high": ci[1],
                             "identifiable_share": float(np.mean(ident[W])) if ident[W]
                             else math.nan})
    onset_rows = [r for r in rows if r["kind"] == "onset"]
    tracked = [r for r in onset_rows if r.get("error") is None]
    det = [r for r in tracked if r.get("detected")]
    delays = np.array([r["delay"] for r in det])
    frac = np.array([r["change_at_alarm"] for r in det])
    onset = {"drives": len(onset_rows), "tracked": len(tracked), "detected": len(det),
             "detected_ci": _cp(len(det), len(tracked)),
             "delay_median_s": float(np.median(delays)) if len(det) else math.nan,
             "delay_ci": _boot(delays[:, None], lambda x: float(np.median(x)), s.n_boot, rng),
             "change_at_alarm_median": float(np.median(frac)) if len(det) else math.nan,
             "change_at_alarm_ci": _boot(frac[:, None], lambda x: float(np.median(x)),
                                         s.n_boot, rng)}
    false_alarms = [{"nominal_per_h": r, "alarms": n, "hours": hours,
                     "rate_per_h": n / hours if hours > 0 else math.nan,
                     "ci": poisson_rate_ci(n, hours) if hours > 0 else (math.nan, math.nan),
                     "retest": r != s.false_alarm_rate} for r, n in fa.items()]
    tp, fp, fn = lap["tp"], lap["fp"], lap["fn"]
    lapses = {**lap, "precision": tp / (tp + fp) if tp + fp else math.nan,
              "precision_ci": _cp(tp, tp + fp), "recall": tp / (tp + fn) if tp + fn
              else math.nan, "recall_ci": _cp(tp, tp + fn)}
    return {"format": "fatigue_sim.reproduce.tracking", "package_version": __version__,
            "settings": s.to_dict(), "drives": rows, "rmse": rmse, "onset": onset,
            "false_alarms": false_alarms, "lapses": lapses,
            "seconds": time.perf_counter() - t0}


def _nan(v: Any) -> Any:
    """JSON's None (a NaN written by ``_clean``) back to NaN, in numbers and pairs."""
    if isinstance(v, dict):
        return {k: _nan(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan(x) for x in v]
    return math.nan if v is None else v


def _markdown(d: dict[str, Any], figure: bool) -> list[str]:
    from .report import md_table

    d = {**d, **{k: _nan(d[k]) for k in ("onset", "lapses", "rmse", "false_alarms")}}

    s = d["settings"]
    L = ["## Fatigue that sets in during a drive: tracking (issue 12)", ""]
    L += [f"{s['onset_drives']} onset drives and {s['null_drives']} drift-free drives of "
          f"{s['minutes']:g} min on mixed roads, drawn from the `drift` campaign's law (the "
          f"`none` level turning `moderate` with its centre at {s['onset'][0]:g}–"
          f"{s['onset'][1]:g} of the drive and a 10–90 % width of {s['width'][0]:g}–"
          f"{s['width'][1]:g} s; lapses 1 → 40 /h with the fatigue); tracked in "
          f"{s['window']:g}-s windows every {s['step']:g} s after a {s['baseline']:g}-s "
          f"baseline, onset CUSUM calibrated to {s['false_alarm_rate']:g} false alarms per "
          f"monitored hour. The numbers are small-sample at this scale; the intervals say "
          f"how small.", ""]
    if figure:
        L += ["![tracking](figures/tracking.png)", ""]

    def ci(c: Any, f: Any = lambda v: f"{v:.3g}") -> str:
        return "-" if c is None or any(v is None or not math.isfinite(v) for v in c) else \
            f"[{f(c[0])}, {f(c[1])}]"

    o = d["onset"]

    def pct(v: float) -> str:
        return f"{100 * v:.0f} %"

    L += ["**Onset detection** (onset drives):", ""]
    L += [md_table(["drives tracked", "detected [95 % CI]", "median delay of the first alarm "
                    "after the transition centre [s] [95 % CI]",
                    "median share of the change at the alarm [95 % CI]"],
                   [[f"{o['tracked']} of {o['drives']}",
                     f"{o['detected']} = {pct(o['detected'] / o['tracked'])} "
                     f"{ci(o['detected_ci'], pct)}" if o["tracked"] else "-",
                     f"{o['delay_median_s']:.0f} {ci(o['delay_ci'], lambda v: f'{v:.0f}')}"
                     if math.isfinite(o["delay_median_s"]) else "-",
                     f"{pct(o['change_at_alarm_median'])} {ci(o['change_at_alarm_ci'], pct)}"
                     if math.isfinite(o["change_at_alarm_median"]) else "-"]]), ""]
    L += ["A negative delay is an alarm before the transition centre: the noise level moves "
          "first and is estimated precisely (docs/design-notes.md, drift section). Bootstrap "
          f"CIs over drives need at least {MIN_BOOT} detected drives (\"-\" otherwise).", ""]
    L += ["**False alarms on drift-free drives** (exact Poisson 95 % CIs; rates above the "
          "nominal one re-test the same window estimates):", ""]
    L += [md_table(["nominal [1/h]", "alarms", "monitored [h]", "measured [1/h] [95 % CI]"],
                   [[f"{r['nominal_per_h']:g}" + (" (re-test)" if r["retest"] else ""),
                     r["alarms"], f"{r['hours']:.2f}",
                     f"{r['rate_per_h']:.2f} {ci(r['ci'], lambda v: f'{v:.2f}')}"]
                    for r in d["false_alarms"]]), ""]
    lp = d["lapses"]
    L += ["**Lapses** (all drives, up to a crash; Clopper–Pearson 95 % CIs):", ""]
    L += [md_table(["true", "found", "false detections", "precision [95 % CI]",
                    "recall [95 % CI]"],
                   [[lp["tp"] + lp["fn"], lp["tp"], lp["fp"],
                     f"{pct(lp['precision'])} {ci(lp['precision_ci'], pct)}"
                     if math.isfinite(lp["precision"]) else "-",
                     f"{pct(lp['recall'])} {ci(lp['recall_ci'], pct)}"
                     if math.isfinite(lp["recall"]) else "-"]]), ""]
    L += ["**Tracking error vs window length** (onset drives, truth at the window centre, "
          "non-overlapping windows; bootstrap 95 % CIs; ms, noise in 10⁻³ deg):", ""]
    rows = []
    for W in s["windows"]:
        for sel in ("identifiable", "all"):
            cells = [f"{W:g}", sel]
            for q in ("Tp", "Th", "td", "Th+td", "noise"):
                r = next(x for x in d["rmse"] if x["window_s"] == W and x["quantity"] == q
                         and x["windows"] == sel)
                f = (lambda v: f"{1000 * math.degrees(v):.1f}") if q == "noise" else \
                    (lambda v: f"{1000 * v:.0f}")
                cells.append(f"{f(r['rmse'])} {ci((r['ci_low'], r['ci_high']), f)}"
                             if r["n"] else "-")
            cells.append(str(r["n"]))
            share = r["identifiable_share"]
            cells.append(pct(share) if math.isfinite(share) else "-")
            rows.append(cells)
    L += [md_table(["W [s]", "windows", "T_p", "T_h", "t_d", "T_h + t_d", "noise", "n",
                    "identifiable share"], rows), ""]
    crashed = [r["drive"] for r in d["drives"] if r["crashed"]]
    failed = [f"{r['drive']} ({r['error']})" for r in d["drives"] if r.get("error")]
    if crashed or failed:
        L += [f"Crashed drives (a lapse in a bend; tracked up to the crash): "
              f"{', '.join(crashed) or 'none'}; not tracked: {', '.join(failed) or 'none'}.",
              ""]
    return L


def _tables(d: dict[str, Any]) -> dict[str, Any]:
    import pandas as pd

    def flat(rows: list[dict[str, Any]]) -> Any:
        out = []
        for r in rows:
            r = dict(r)
            for k in [k for k, v in r.items() if isinstance(v, list | tuple)]:
                v = r.pop(k)
                r[f"{k}_low"], r[f"{k}_high"] = v[0], v[1]
            out.append(r)
        return pd.DataFrame(out)

    return {"tracking_rmse": pd.DataFrame(d["rmse"]),
            "tracking_drives": pd.DataFrame(d["drives"]),
            "tracking_onset": flat([d["onset"]]),
            "tracking_false_alarms": flat(d["false_alarms"]),
            "tracking_lapses": flat([d["lapses"]])}


def tracking_section(spec: Any, folder: Path, figures: Path, progress: bool = False, *,
                     executor: Any = None, workers: int | None = None,
                     scheduler: str | None = None) -> TrackingSection | None:
    """The section for reproduction ``spec`` (None for custom specs): computed (the drives on
    ``executor``, see :func:`run_tracking`), or reused from ``folder/section.json`` when its
    settings and package version match; the figure is copied into ``figures``."""
    s = SETTINGS.get(spec.name)
    if s is None:
        return None
    t0 = time.perf_counter()
    folder.mkdir(parents=True, exist_ok=True)
    saved, fig = folder / "section.json", folder / "tracking.png"
    data = None
    if saved.is_file():
        try:
            old = json.loads(saved.read_text())
            if old.get("settings") == s.to_dict() and old.get("package_version") == __version__:
                data = old
        except (OSError, ValueError):
            data = None
    if data is None:
        data = run_tracking(s, fig, progress, executor=executor, workers=workers,
                            scheduler=scheduler)
        from .report import _clean

        write_atomic(saved, json_bytes(_clean(data)))
        data = json.loads(saved.read_text())
    figs: dict[str, Path] = {}
    if fig.is_file():
        figures.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(fig, figures / "tracking.png")
        figs["tracking"] = figures / "tracking.png"
    return TrackingSection(tables=_tables(data), markdown=_markdown(data, bool(figs)),
                           figures=figs, seconds=time.perf_counter() - t0, data=data)
