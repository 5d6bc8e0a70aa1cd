"""The stages that compute: the output directory, compilation, the dataset, the identification
pipelines and the convergence benchmark. Each is resumable and deterministic.

Layout of a reproduction directory::

    experiment.json             the spec (its identity; a different one is refused)
    dataset/                    the campaign's dataset (fatigue_sim.dataset.generate)
    identification/KEY.parquet  one identification campaign per pipeline (identify_dataset)
    identification/KEY.retry-N.parquet   retries of the episodes that failed before
    convergence/RUN.json        one Fig. 3 run per (record, method, seed)
    figures/ tables/ report.md report.json   written last (see :mod:`.report`)
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import json
import math
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._storage import json_bytes, locked, write_atomic
from .._version import __version__
from ..campaign import CampaignSpec
from ..dataset import Dataset, DatasetError, generate, load
from ..executors import default_workers, open_executor
from ..identification import identify, identify_dataset
from .spec import Pipeline, ReproduceSpec

__all__ = ["EXPERIMENT_NAME", "WARM_UP_PARTS", "ReproduceError", "WarmUpTask",
           "convergence_records", "open_output", "run_warm_up_part", "stage_convergence",
           "stage_generate", "stage_identify", "warm_up"]

FORMAT = "fatigue_sim.reproduce"
FORMAT_VERSION = 1
EXPERIMENT_NAME = "experiment.json"
LOCK_NAME = ".lock"
OUTPUTS = ("report.md", "report.json", "figures", "tables")


class ReproduceError(ValueError):
    """A reproduction cannot run as asked; the message is one line saying why and what to do."""


# --------------------------------------------------------------------------------------------
# the output directory
# --------------------------------------------------------------------------------------------
def _experiment_record(spec: ReproduceSpec) -> dict[str, Any]:
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "package_version": __version__,
            "spec": spec.to_dict()}


def check_output(out: Path, spec: ReproduceSpec) -> bool:
    """Refuse a directory that holds something else; True if it holds this experiment."""
    if out.exists() and not out.is_dir():
        raise ReproduceError(f"{out} exists and is not a directory")
    if not out.exists():
        return False
    entries = [p.name for p in out.iterdir() if p.name != LOCK_NAME]
    if not entries:
        return False
    exp = out / EXPERIMENT_NAME
    if not exp.is_file():
        shown = ", ".join(sorted(entries)[:4]) + (" ..." if len(entries) > 4 else "")
        raise ReproduceError(f"{out} is not empty ({shown}) and holds no reproduction (no "
                             f"{EXPERIMENT_NAME}): choose a new or empty --out directory")
    try:
        old = json.loads(exp.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ReproduceError(f"{exp} is unreadable ({exc}): delete the directory or choose "
                             f"another --out") from None
    if not isinstance(old, dict) or old.get("format") != FORMAT:
        raise ReproduceError(f"{exp} is not a fatigue_sim reproduction record")
    if old.get("spec") != spec.to_dict():
        try:
            diff = ReproduceSpec.from_dict(old["spec"]).differences(spec)
        except (ValueError, KeyError, TypeError):
            diff = ["?"]
        raise ReproduceError(
            f"{out} holds a different experiment ({old.get('spec', {}).get('name', '?')!r}; "
            f"differing: {', '.join(diff[:6]) or '?'}{' ...' if len(diff) > 6 else ''}): choose "
            f"another --out, or re-run with the spec it holds (its {EXPERIMENT_NAME})")
    if old.get("package_version") != __version__:
        raise ReproduceError(f"{out} was made by fatigue_sim {old.get('package_version')}; this "
                             f"is {__version__}: finish it with that version or use a new --out")
    return True


@contextlib.contextmanager
def open_output(out: Path, spec: ReproduceSpec) -> Iterator[bool]:
    """Check, create and lock the output directory; yields True when it resumes this experiment.

    ``experiment.json`` is written before any work, so a later run recognises the directory.
    """
    existed = check_output(out, spec)
    out.mkdir(parents=True, exist_ok=True)
    with locked(out, LOCK_NAME, ReproduceError):
        if not existed:
            write_atomic(out / EXPERIMENT_NAME, json_bytes(_experiment_record(spec)), fsync=True)
        yield existed


# --------------------------------------------------------------------------------------------
# compilation
# --------------------------------------------------------------------------------------------
WARM_UP_PARTS = ("generate", "tracking", "identify")
"""The warm-up's parts: ``generate`` (a one-episode campaign: the closed loop, the speed maps),
``tracking`` (the tracking section's tiny drives: the drift closed loop, the window replays and
their Jacobians, the CUSUM calibration) and ``identify`` (every pipeline and benchmark method on
the generated episode). The first two share no cached kernel, so they compile in two processes
at once; ``identify`` follows them (its record's arrays give two small kernels other
signatures than the tracking drives do: docs/design-notes.md, "Issue 13, round 4")."""


@dataclass(frozen=True)
class WarmUpTask:
    """One part of the warm-up (picklable for a worker process)."""

    part: str
    spec: ReproduceSpec
    campaign: CampaignSpec
    scratch: str


def _tiny_campaign(campaign: CampaignSpec) -> CampaignSpec:
    return campaign.replace(
        name="warmup", profiles=campaign.profiles[:1], levels=campaign.levels[:1],
        vehicles=campaign.vehicles[:1], road_kinds=campaign.road_kinds[:1], repetitions=1,
        duration=round(round(6.0 / campaign.dt) * campaign.dt, 12), episodes_per_part=1)


def _compile_parallel_replay(scratch: Path) -> None:
    """Compile (or load) the parallel closed loop and speed maps the analysis's replays run in
    the parent on its numba threads (:mod:`.replay`), with the arguments they give them: one
    replay of the warm-up's episode with the parallel kernels forced (one thread here)."""
    from .. import _kernels as K
    from .replay import replay

    ds = load(scratch, verify="size")
    t = ds.episode(0).truth
    saved = K.launch
    K.launch = lambda serial, parallel, work, rows, *args: parallel(*args)
    try:
        replay(ds, np.array([0]), np.array([[t.Tp, t.Th, t.td]]))
    finally:
        K.launch = saved


def run_warm_up_part(task: WarmUpTask) -> float:
    """Compile (or load from numba's cache) the kernels of one warm-up part, on one numba
    thread (as the stages' workers run: their serial kernels, not the parallel ones). Returns
    the seconds spent."""
    import numba

    t0 = time.perf_counter()
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    spec, scratch = task.spec, Path(task.scratch)
    try:
        if task.part == "generate":
            generate(_tiny_campaign(task.campaign), scratch, workers=1, progress=False)
            _compile_parallel_replay(scratch)
        elif task.part == "tracking":
            from .tracking import warm_up_tracking

            warm_up_tracking()
        elif task.part == "identify":
            rec = load(scratch).episode(0)
            runs: dict[tuple[str, str], str] = {}
            for p in spec.pipelines:
                runs[(p.method, p.objective)] = p.intervals
            for m in spec.convergence.methods:
                runs.setdefault((m, spec.convergence.objective), "none")
            for (method, objective), intervals in runs.items():
                try:
                    identify(rec, rec.road, rec.driver_vehicle, method=method,
                             objective=objective, budget=180, seed=0, intervals=intervals,
                             check_stability=True)
                except ValueError:
                    pass  # a 6-s record may defeat an interval method; the kernels are compiled
        else:
            raise ValueError(f"warm-up part must be one of {', '.join(WARM_UP_PARTS)}, got "
                             f"{task.part!r}")
    finally:
        numba.set_num_threads(threads)
    return time.perf_counter() - t0


def _compile_speed_maps() -> None:
    """Compile (or load) the serial speed-map kernel, the only cached kernel that both
    ``generate`` and ``tracking`` call, with the one signature every caller gives it
    (``_closed_loop.vehicle_maps``: C-contiguous float64 arrays)."""
    from .. import _kernels as K
    from ..vehicle import VehicleParams

    vp = VehicleParams().packed()[None, :].copy()
    K.speed_maps_serial(vp, np.full((1, 3), 20.0), 0.01, np.empty((1, 2, 6)))


def warm_up(spec: ReproduceSpec, campaign: CampaignSpec, scratch: Path, *,
            executor: Any = None, workers: int | None = None) -> float:
    """Compile (or load from numba's cache) the kernels of every stage before the stages'
    workers start, so that they load them from the cache instead of each compiling them.

    The parts (:data:`WARM_UP_PARTS`) run on one numba thread, as the workers do. With local
    worker processes (``executor`` None or ``"local"``, two or more ``workers``) ``generate``
    and ``tracking`` compile at once in two fresh processes, then ``identify`` in one; numba's
    cache, on this machine's disk, is what they share with the stages' workers. Otherwise
    (one worker, ``"inline"``, Dask or a custom executor) the parts run here, one after the
    other. Two processes never compile the same kernel at once: numba's cache index is not safe
    for that (two signatures saved at once can be given the same data file). Returns the
    seconds spent.
    """
    from .tracking import SETTINGS

    t0 = time.perf_counter()
    if scratch.exists():
        shutil.rmtree(scratch)
    parts = [p for p in WARM_UP_PARTS if p != "tracking" or spec.name in SETTINGS]

    def task(part: str) -> WarmUpTask:
        return WarmUpTask(part, spec, campaign, str(scratch))

    local = executor in (None, "local") and (
        workers if workers is not None else default_workers()) >= 2
    try:
        if not local:
            for p in parts:
                run_warm_up_part(task(p))
        else:
            _compile_speed_maps()  # the one kernel both first parts call: compiled once, here
            with open_executor(executor, 2, max_tasks=2) as handle:
                first = [handle.executor.submit(run_warm_up_part, task(p))
                         for p in parts if p != "identify"]
                try:
                    for fut in first:
                        fut.result()
                except BaseException:
                    for fut in first:
                        fut.cancel()
                    raise
                handle.executor.submit(run_warm_up_part, task("identify")).result()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return time.perf_counter() - t0


# --------------------------------------------------------------------------------------------
# dataset
# --------------------------------------------------------------------------------------------
def stage_generate(campaign: CampaignSpec, out: Path, *, executor: Any, workers: int | None,
                   scheduler: str | None, progress: bool, repair: bool
                   ) -> tuple[Dataset, dict[str, Any]]:
    """Generate the dataset, resume an interrupted generation, or verify a finished one.

    A finished dataset that fails its checksums is an error (exit 2) unless ``repair``, which
    regenerates the damaged files.
    """
    t0 = time.perf_counter()
    manifest = out / "manifest.json"
    complete = False
    if manifest.is_file():
        try:
            complete = json.loads(manifest.read_text()).get("status") == "complete"
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            complete = False
    if complete and not repair:
        try:
            ds = load(out, verify="full")
        except DatasetError as exc:
            msg = str(exc).split(": re-run generate")[0]
            raise ReproduceError(f"the dataset fails its integrity check ({msg}): re-run with "
                                 f"--repair to regenerate the damaged files") from None
        if not ds.spec.same_as(campaign):
            raise ReproduceError(f"{out} holds a different campaign than this experiment's: "
                                 f"delete it or choose another --out")
        return ds, {"generated_parts": 0, "reused_parts": campaign.n_parts,
                    "seconds": time.perf_counter() - t0, "executor": "verified"}
    res = generate(campaign, out, executor=executor, progress=progress, workers=workers,
                   scheduler=scheduler)
    ds = load(out, verify="size")  # generate has just verified or written every file
    return ds, {"generated_parts": res.parts_generated, "reused_parts": res.parts_reused,
                "seconds": time.perf_counter() - t0, "executor": res.executor,
                "diverged": res.diverged, "max_pooled_redraw_rate": res.max_pooled_redraw_rate}


# --------------------------------------------------------------------------------------------
# identification
# --------------------------------------------------------------------------------------------
def _merge(base: Any, retry: Any) -> Any:
    """Rows of ``retry`` replace the rows of ``base`` with the same (episode, method, objective)."""
    import pandas as pd

    key = ["episode_id", "method", "objective"]
    keep = base.merge(retry[key], on=key, how="left", indicator=True)["_merge"] == "left_only"
    out = pd.concat([base[keep.to_numpy()], retry], ignore_index=True)
    return out.sort_values(key, kind="stable").reset_index(drop=True)


def _campaign_ids(path: Path) -> list[int] | None:
    """Episode ids of a finished identification campaign file (None if unreadable)."""
    import pyarrow.parquet as pq

    try:
        meta = json.loads((pq.read_schema(path).metadata or {}).get(b"fatigue_sim", b"{}"))
        return sorted(int(i) for i in meta["identification"]["episode_ids"])
    except Exception:
        return None


def stage_identify(ds: Dataset, pipeline: Pipeline, folder: Path, *, seed: int,
                   executor: Any, workers: int | None, scheduler: str | None, progress: bool,
                   extra_options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
    """Identify every episode with one pipeline; retry the episodes that failed before, once
    per run, with the same seeds (``KEY.retry-N.parquet``). Returns (rows, info)."""
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    options = {**dict(pipeline.options), **(extra_options or {})} or None

    def campaign(ids: Any, out: Path) -> Any:
        return identify_dataset(ds.path, methods=(pipeline.method,),
                                objectives=(pipeline.objective,), seed=seed,
                                budget=pipeline.budget, intervals=pipeline.intervals,
                                options=options, ids=ids, out=out, executor=executor,
                                workers=workers, scheduler=scheduler, progress=progress)

    res = campaign(None, folder / f"{pipeline.key}.parquet")
    rows = res.table.to_pandas()
    run, reused = res.tasks_run, res.tasks_reused
    attempt, retried = 1, res.retried  # identify_dataset re-runs earlier failures itself
    while True:
        failed = sorted(int(i) for i in rows.loc[rows["error"].notna(), "episode_id"])
        if not failed:
            break
        path = folder / f"{pipeline.key}.retry-{attempt}.parquet"
        parts = path.with_name(path.name + ".parts")
        if path.exists() and _campaign_ids(path) != failed:
            path.unlink()  # superseded: the rows it retried have changed since
        earlier = path.exists() or parts.exists()
        if not earlier and retried:
            break  # one new retry per run
        if not earlier:
            retried = len(failed)
        try:
            r = campaign(failed, path)
        except DatasetError:
            if not parts.exists():
                raise
            shutil.rmtree(parts)  # unfinished tasks of a superseded retry
            r = campaign(failed, path)
        rows = _merge(rows, r.table.to_pandas())
        run += r.tasks_run
        attempt += 1
    n_fail = int(rows["error"].notna().sum())
    return rows, {"seconds": time.perf_counter() - t0, "tasks_run": run, "tasks_reused": reused,
                  "retried_this_run": retried, "failed": n_fail, "attempts": attempt - 1}


# --------------------------------------------------------------------------------------------
# convergence benchmark (Fig. 3, claim C1)
# --------------------------------------------------------------------------------------------
def convergence_records(spec: ReproduceSpec, ds: Dataset) -> list[int]:
    """Episode ids of the benchmark: per road kind and level, repetition 0 of the ``average``
    profile in the ``default`` car (or the campaign's first profile / vehicle)."""
    eps = ds.episodes
    cols = {c: eps.column(c).to_numpy(zero_copy_only=False) for c in
            ("episode_id", "profile", "vehicle", "road_kind", "level", "repetition")}
    camp = ds.spec
    prof = "average" if "average" in camp.profiles else camp.profiles[0]
    names = [v.name for v in camp.vehicles]
    veh = "default" if "default" in names else names[0]
    out = []
    for kind in spec.convergence.road_kinds:
        if kind not in camp.road_kinds:
            continue
        for level in camp.levels:
            hit = np.flatnonzero((cols["profile"] == prof) & (cols["vehicle"] == veh)
                                 & (cols["road_kind"] == kind) & (cols["level"] == level)
                                 & (cols["repetition"] == 0))
            if hit.size:
                out.append(int(cols["episode_id"][hit[0]]))
    return out


@dataclass(frozen=True)
class ConvergenceTask:
    """One Fig. 3 run (picklable for worker processes)."""

    dataset: str
    episode_id: int
    method: str
    seed_index: int
    seed: int
    objective: str
    budget: int
    options: tuple[tuple[str, Any], ...]
    path: str
    pin_threads: bool

    @property
    def key(self) -> dict[str, Any]:
        return {"episode_id": self.episode_id, "method": self.method,
                "seed_index": self.seed_index, "seed": self.seed, "objective": self.objective,
                "budget": self.budget, "options": dict(self.options)}


_DS_CACHE: dict[str, Dataset] = {}


def run_convergence_task(task: ConvergenceTask) -> dict[str, Any]:
    """Run one benchmark identification; write its best-cost curve (as change points)."""
    if task.pin_threads:
        import numba

        numba.set_num_threads(1)
    ds = _DS_CACHE.get(task.dataset)
    if ds is None:
        ds = load(task.dataset, verify="size")  # the parent verified the checksums
        _DS_CACHE.clear()
        _DS_CACHE[task.dataset] = ds
    rec = ds.episode(task.episode_id)
    t0 = time.perf_counter()
    res = identify(rec, rec.road, rec.driver_vehicle, method=task.method,
                   objective=task.objective, budget=task.budget, seed=task.seed,
                   intervals="none", check_stability=False, options=dict(task.options) or None)
    wall = time.perf_counter() - t0
    curve = np.asarray(res.history["best_per_eval"], float)
    better = np.flatnonzero(np.diff(curve, prepend=np.inf) < 0)
    out = {**task.key, "n_evals": int(res.n_evals), "cost": float(res.cost),
           "params": {k: float(v) for k, v in res.params.items()},
           "evals": (better + 1).tolist(), "best": curve[better].tolist(),
           "wall_time": float(res.wall_time), "seconds": wall}
    write_atomic(Path(task.path), json_bytes(out))
    return out


def _read_run(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(d, dict) or any(d.get(k) != v for k, v in key.items()):
        return None
    if not all(isinstance(d.get(k), list) for k in ("evals", "best")):
        return None
    return d


def stage_convergence(spec: ReproduceSpec, ds: Dataset, folder: Path, *, executor: Any,
                      workers: int | None, scheduler: str | None, progress: bool,
                      on_result: Callable[[int], None] | None = None
                      ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Run (or reuse) every benchmark run; returns the runs and timing info."""
    from tqdm.auto import tqdm

    conv = spec.convergence
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    tasks = []
    for e in convergence_records(spec, ds):
        for s in range(conv.seeds):
            ss = np.random.SeedSequence(conv.seed, spawn_key=(e, s))
            seed = int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
            for m in conv.methods:
                opts = tuple(sorted(conv.method_options(m).items()))
                tasks.append(ConvergenceTask(
                    str(ds.path), e, m, s, seed, conv.objective, conv.budget, opts,
                    str(folder / f"{m}-e{e:05d}-s{s:02d}.json"), False))
    runs: dict[int, dict[str, Any]] = {}
    for j, t in enumerate(tasks):
        d = _read_run(Path(t.path), t.key)
        if d is not None:
            runs[j] = d
    pending = [j for j in range(len(tasks)) if j not in runs]
    reused = len(runs)
    for stale in folder.glob(".*.tmp"):
        with contextlib.suppress(OSError):
            stale.unlink()
    if pending:
        with open_executor(executor, workers, scheduler, max_tasks=len(pending)) as handle:
            bar = tqdm(total=len(tasks), initial=reused, desc="convergence (Fig. 3)",
                       unit="run", disable=not progress)
            window = 1 if handle.kind == "inline" else max(1, 2 * handle.workers)
            todo = iter(pending)
            inflight: dict[cf.Future, int] = {}

            def fill() -> None:
                while len(inflight) < window:
                    j = next(todo, None)
                    if j is None:
                        return
                    t = tasks[j]
                    if handle.pin_in_task:
                        t = dataclasses.replace(t, pin_threads=True)
                    inflight[handle.executor.submit(run_convergence_task, t)] = j

            try:
                fill()
                while inflight:
                    fin, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
                    for fut in fin:
                        j = inflight.pop(fut)
                        runs[j] = fut.result()
                        bar.update()
                    fill()
            except BaseException:
                for fut in inflight:
                    fut.cancel()
                raise
            finally:
                bar.close()
    ordered = [runs[j] for j in range(len(tasks))]
    secs = [r["seconds"] for r in ordered]
    return ordered, {"seconds": time.perf_counter() - t0, "runs": len(tasks),
                     "runs_reused": reused, "run_seconds_total": float(math.fsum(secs))}
