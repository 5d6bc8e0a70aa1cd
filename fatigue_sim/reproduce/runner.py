"""``run()``: the paper's experiment end to end (generate → identify → benchmark → analyse →
report), resumable and deterministic."""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..machine import library_versions, machine_line
from .analysis import analyse
from .report import Report, publish, render_markdown, report_dict, write_staging
from .spec import ReproduceSpec, resolve_spec
from .stages import (
    open_output,
    stage_convergence,
    stage_generate,
    stage_identify,
    warm_up,
)
from .vehicle_models import get_vehicle_model

__all__ = ["default_out", "run"]


def default_out(spec: ReproduceSpec) -> Path:
    """``reproduce_<name>`` (``reproduce_<name>_null`` for the null campaign)."""
    return Path(f"reproduce_{spec.name}" + ("_null" if spec.null else ""))


def _say(progress: bool, msg: str) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


def run(scale: str | Path | ReproduceSpec = "quick", out: str | Path | None = None, *,
        methods: str | list[str] | None = None, null: bool | None = None,
        vehicle_model: str | None = None, workers: int | None = None, executor: Any = None,
        scheduler: str | None = None, progress: bool = True, repair: bool = False,
        command: str | None = None) -> Report:
    """Reproduce the paper's experiment and test its conclusions against the known truth.

    Parameters
    ----------
    scale : {"quick", "paper"}, path to a spec TOML, or ReproduceSpec
        ``quick``: 72 episodes and a reduced RCQGA budget (minutes); ``paper``: the full
        2,520-episode experiment at the paper's settings.
    out : path, optional
        Output directory (default ``reproduce_<scale>``): new, empty, or holding this same
        experiment (then finished work is reused and the rest done).
    methods : str or list, optional
        Pipelines, e.g. ``"rcqga,lsq"`` or ``["rcqga:paper", "cmaes:ml"]`` (default: RCQGA with
        J_E, the faithful pipeline, and CMA-ES with ML, the strong baseline).
    null : bool, optional
        Run the null campaign (a truth law without fatigue effects; :mod:`.null`).
    vehicle_model : str, optional
        Plant of the records (:data:`.vehicle_models.VEHICLE_MODELS`; ``"linear"``).
    workers, executor, scheduler
        Where the work runs (as for :func:`fatigue_sim.dataset.generate`): local processes,
        ``"inline"``, or ``"dask"`` with a scheduler address. Never changes a number.
    progress : bool
        Progress bars and stage messages on stderr.
    repair : bool
        Regenerate damaged dataset files instead of stopping at a failed checksum.

    Returns
    -------
    Report

    Raises
    ------
    ValueError
        Bad input or an output directory holding something else (the message says what).
    """
    from tqdm.auto import tqdm

    t_start = time.perf_counter()
    spec = resolve_spec(scale, methods=methods, null=null, vehicle_model=vehicle_model)
    out_dir = Path(out) if out is not None else default_out(spec)
    out_dir = out_dir.expanduser().absolute()
    campaign = spec.effective_campaign()
    command = command or f"fatigue_sim.reproduce.run({spec.name!r}, {str(out_dir)!r})"
    timings: dict[str, float] = {}
    with open_output(out_dir, spec) as resumed:
        for stale in out_dir.glob(".staging-*"):
            shutil.rmtree(stale, ignore_errors=True)
        _say(progress, f"reproduce {spec.name!r}{' (null campaign)' if spec.null else ''}: "
             f"{campaign.describe()}")
        if not (executor == "inline" or (executor is None and workers == 1)):
            # worker processes then load the kernels from numba's cache
            _say(progress, "compiling the kernels (numba; cached after the first run) ...")
            timings["compile (warm-up)"] = warm_up(spec, campaign, out_dir / ".warmup",
                                                   executor=executor, workers=workers)
        ds, ginfo = stage_generate(campaign, out_dir / "dataset", executor=executor,
                                   workers=workers, scheduler=scheduler, progress=progress,
                                   repair=repair)
        timings["generate"] = ginfo["seconds"]
        rows, per_record, iinfo = {}, {}, {}
        for p in spec.pipelines:
            _say(progress, f"identification: {p.label} ({p.key}), intervals {p.intervals}")
            rows[p.key], iinfo[p.key] = stage_identify(
                ds, p, out_dir / "identification", seed=spec.identification_seed,
                executor=executor, workers=workers, scheduler=scheduler, progress=progress)
            timings[f"identify {p.key}"] = iinfo[p.key]["seconds"]
            ok = rows[p.key][rows[p.key]["error"].isna()]
            per_record[p.key] = float(np.median(ok["time"])) if len(ok) else float("nan")
        runs, cinfo = stage_convergence(spec, ds, out_dir / "convergence", executor=executor,
                                        workers=workers, scheduler=scheduler,
                                        progress=progress)
        timings["convergence (Fig. 3)"] = cinfo["seconds"]
        staging = out_dir / f".staging-{os.getpid()}"
        steps = ["claims: tests and bootstrap", "closed-loop replays", "tables",
                 "variance split", "classification (nested CV) and Bayes-optimal accuracy",
                 "figures"]
        bar = tqdm(total=len(steps), desc="analysis", unit="step", disable=not progress)
        calls = [0]

        def step(msg: str) -> None:
            if calls[0]:
                bar.update(1)
            calls[0] += 1
            bar.set_postfix_str(msg[:40])

        t0 = time.perf_counter()
        try:
            res = analyse(spec, campaign, ds, rows, runs, staging / "figures", step)
            bar.update(1)
            timings["analysis"] = time.perf_counter() - t0
            # ---- issue 12: the tracking section (reproduce/tracking.py) ----
            from .tracking import tracking_section

            trk = tracking_section(spec, out_dir / "tracking", staging / "figures", progress,
                                   executor=executor, workers=workers, scheduler=scheduler)
            if trk is not None:
                res.tables.update(trk.tables)
                res.figures.update(trk.figures)
                timings["tracking (issue 12)"] = trk.seconds
            # ---- end issue 12 ----
            timings["total"] = time.perf_counter() - t_start
            import pandas as pd

            res.tables["timings"] = pd.DataFrame(
                [{"stage": k, "seconds": v} for k, v in timings.items()]
                + [{"stage": f"median per record, {k}", "seconds": v}
                   for k, v in per_record.items()])
            res.tables["failures"] = pd.DataFrame(
                [{"pipeline": k, "episode_id": e, "error": m} for k, f in res.failures.items()
                 for e, m in zip(f["episodes"], f["errors"])],
                columns=["pipeline", "episode_id", "error"])
            info = {"command": command, "version": __version__, "campaign": campaign,
                    "machine": machine_line(), "libraries": library_versions(),
                    "wall": timings["total"], "timings": timings, "per_record": per_record,
                    "vehicle_model": get_vehicle_model(spec.vehicle_model).description,
                    "resumed": "resumed: finished work reused" if resumed else "fresh run",
                    "tracking_md": trk.markdown if trk is not None else []}  # issue 12
            md = render_markdown(spec, res, info)
            data = report_dict(spec, res, info)
            data["stages"] = {"generate": ginfo, "identify": iinfo, "convergence": cinfo}
            from .report import _clean

            data = _clean(data)
            tables = {k: v for k, v in res.tables.items()}
            write_staging(staging, md, data, tables)
            publish(out_dir, staging)
        finally:
            bar.close()
            with contextlib.suppress(OSError):
                if staging.exists():
                    shutil.rmtree(staging, ignore_errors=True)
    figures = {k: out_dir / "figures" / Path(v).name for k, v in res.figures.items()}
    return Report(path=out_dir, spec=spec, tables=res.tables, figures=figures,
                  verdicts=res.verdicts, timings=timings, failures=res.failures,
                  command=command, results=data["results"])
