"""Reading and writing trajectories (Parquet with units and metadata, or CSV + JSON sidecar).

Table layout (long format): one row per (episode, step) with columns ``episode``, ``k`` and the
per-step fields of :data:`fatigue_sim.simulate.FIELDS` in SI units. Parquet files carry, in the
schema metadata under ``fatigue_sim``, a JSON document with the schema version, units, dt, the
preview grid, and per episode the road (JSON), vehicle, driver and seed. CSV files carry the same
document in a sidecar ``<file>.meta.json``. Writes are atomic (temporary file, then rename).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from . import __version__
from .simulate import FIELDS, UNITS, Trajectory

SCHEMA_VERSION = 1
META_KEY = b"fatigue_sim"
FORMATS = ("parquet", "csv")


def _episode_meta(traj: Trajectory) -> list[dict[str, Any]]:
    out = []
    for ep in traj:
        drv = ep.driver
        out.append({
            "road": ep.road.to_dict(),
            "vehicle": ep.vehicle.to_dict(),
            "driver": {**drv.params.as_dict(), "form": drv.form, "blend": drv.blend,
                       "u_min": drv.u_min,
                       "vehicle": None if drv.vehicle is None else drv.vehicle.to_dict()},
            "seed": ep.seed,
            "diverged": bool(ep.diverged),
            "diverged_at": int(ep.diverged_at),
        })
    return out


def trajectory_metadata(traj: Trajectory) -> dict[str, Any]:
    """The JSON metadata document stored with a trajectory."""
    sn = traj.sensor_noise
    return {
        "schema_version": SCHEMA_VERSION,
        "package_version": __version__,
        "units": UNITS,
        "dt": traj.dt,
        "n_steps": traj.n_steps,
        "preview": {"dtau": traj.preview.dtau, "horizon": traj.preview.horizon},
        "sensor_noise": None if sn is None else {
            "y": sn.y, "ydot": sn.ydot, "yddot": sn.yddot, "delta_sw": sn.delta_sw},
        "episodes": _episode_meta(traj),
    }


def trajectory_table(traj: Trajectory) -> pa.Table:
    """Long-format Arrow table of a trajectory (single or batch)."""
    B, N = traj.batch_size, traj.n_steps
    cols: dict[str, Any] = {
        "episode": np.repeat(np.arange(B, dtype=np.int32), N),
        "k": np.tile(np.arange(N, dtype=np.int32), B),
    }
    for name in FIELDS:
        arr = np.broadcast_to(getattr(traj, name), (B, N) if traj.batched else (N,))
        cols[name] = np.ascontiguousarray(arr).reshape(-1)
    table = pa.table(cols)
    fields = [table.schema.field(n).with_metadata({"unit": UNITS[n]}) if n in UNITS
              else table.schema.field(n) for n in table.column_names]
    return table.cast(pa.schema(fields))


def _atomic(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def write_trajectory(traj: Trajectory, path: str | os.PathLike[str], fmt: str | None = None
                     ) -> Path:
    """Write a trajectory to Parquet (default for ``.parquet``) or CSV (``.csv``).

    The file appears complete or not at all; a CSV also gets ``<path>.meta.json``.
    """
    path = Path(path)
    fmt = fmt or ("csv" if path.suffix.lower() == ".csv" else "parquet")
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    if not path.parent.exists():
        raise ValueError(f"output directory does not exist: {path.parent}")
    meta = json.dumps(trajectory_metadata(traj))
    table = trajectory_table(traj)
    tmp = _atomic(path)
    try:
        if fmt == "parquet":
            table = table.replace_schema_metadata({META_KEY: meta.encode()})
            pq.write_table(table, tmp, compression="zstd")
        else:
            pacsv.write_csv(table, tmp)
            side = path.with_name(path.name + ".meta.json")
            side_tmp = _atomic(side)
            side_tmp.write_text(meta)
            os.replace(side_tmp, side)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def read_trajectory_table(path: str | os.PathLike[str]) -> tuple[pa.Table, dict[str, Any]]:
    """The table and metadata document of a file written by :func:`write_trajectory`."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"file not found: {path}")
    try:
        if path.suffix.lower() == ".csv":
            table = pacsv.read_csv(path)
            side = path.with_name(path.name + ".meta.json")
            meta = json.loads(side.read_text()) if side.is_file() else {}
        else:
            table = pq.read_table(path)
            raw = (table.schema.metadata or {}).get(META_KEY)
            meta = json.loads(raw) if raw else {}
    except (pa.ArrowInvalid, OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    return table, meta
