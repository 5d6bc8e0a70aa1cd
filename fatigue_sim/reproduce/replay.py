"""Closed-loop replays (paper Fig. 5, claim C2): does the identified model reproduce the track?

Each episode is re-simulated in closed loop on its own road, car and speed profile, from its own
start, with the identified (T_p, T_h, t_d) and no disturbance — the paper's "theoretical
trajectory" — and compared with the recorded track: the RMS of the difference in lateral offset
over the samples after the first 2 s. The same replay with the *true* parameters gives the part
of that difference the disturbance alone makes (the noise floor), which only a synthetic
experiment can show.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..dataset import Dataset
from ..drivers import DriverParams
from ..simulate import simulate

__all__ = ["WARMUP", "replay", "track_differences"]

WARMUP = 2.0  # s skipped at the start (the start transient, as the objective does)
CHUNK = 48  # episodes per batched simulation (memory ~ CHUNK x steps x 17 x 8 bytes)


def replay(ds: Dataset, episode_ids: np.ndarray, params: np.ndarray,
           recs: Sequence[Any] | None = None) -> Any:
    """Noise-free closed-loop replays of episodes with parameters ``params`` (n, 3) [s]
    (``recs``: the episodes' records, if already loaded)."""
    if recs is None:
        recs = [ds.episode(int(i)) for i in episode_ids]
    spec = ds.spec
    drivers = [DriverParams(float(p[0]), float(p[1]), float(p[2]), 0.0) for p in params]
    return simulate([r.road for r in recs], [r.vehicle for r in recs], drivers,
                    speed=spec.speed, duration=spec.duration, dt=spec.dt,
                    seed=[0] * len(recs), preview=spec.preview)


def track_differences(ds: Dataset, params: Mapping[str, Any], progress: Any = None) -> Any:
    """RMS lateral-offset difference [m] between each recorded track and its replays.

    Parameters
    ----------
    ds : Dataset
    params : mapping
        Source name → DataFrame with ``episode_id`` and ``Tp``, ``Th``, ``td`` (the episodes to
        replay with that source's parameters).

    Returns
    -------
    pandas.DataFrame
        One row per (source, episode): ``rms_diff`` [m], ``max_diff`` [m], ``diverged``.
    """
    import pandas as pd

    spec = ds.spec
    k0 = int(round(WARMUP / spec.dt))
    srcs = [(source, frame["episode_id"].to_numpy(int),
             frame[["Tp", "Th", "td"]].to_numpy(float)) for source, frame in params.items()]
    found: dict[str, list[dict[str, Any]]] = {source: [{}] * len(ids)
                                              for source, ids, _ in srcs}
    # blocks of episodes, each loaded once for every source (a record's row group is the
    # costly read); the recorded y is the record's own. Replays of a batch do not depend on
    # the other episodes in it, so the rows are those of one source at a time.
    every = np.unique(np.concatenate([ids for _, ids, _ in srcs])) if srcs else []
    for a in range(0, len(every), CHUNK):
        block = every[a:a + CHUNK]
        recs = {int(i): ds.episode(int(i)) for i in block}
        for source, ids, theta in srcs:
            sel = np.flatnonzero(np.isin(ids, block))
            if sel.size == 0:
                continue
            mine = ids[sel]
            tr = replay(ds, mine, theta[sel], [recs[int(i)] for i in mine])
            y_rep = np.asarray(tr.y).reshape(len(mine), -1)
            div = np.asarray(tr.diverged).reshape(-1)
            for j, (p, e) in enumerate(zip(sel, mine)):
                d = y_rep[j, k0:] - np.asarray(recs[int(e)].y)[k0:]
                found[source][p] = {"source": source, "episode_id": int(e),
                                    "rms_diff": float(np.sqrt(np.mean(d**2))),
                                    "max_diff": float(np.max(np.abs(d))),
                                    "diverged": bool(div[j])}
            if progress is not None:
                progress(len(mine))
    rows = [r for source, _, _ in srcs for r in found[source]]
    return pd.DataFrame(rows)
