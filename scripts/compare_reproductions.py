"""Do two ``fatigue-sim reproduce`` output directories hold the same results?

    python scripts/compare_reproductions.py OLD_DIR NEW_DIR

Compares every identification row of every pipeline (all columns but the timings, NaN-aware:
NaN equals NaN) and every table of the report except the timing tables, and prints what
differs. Exit status 0 when everything but the timings is the same, 1 otherwise. This is the
check behind "a speed-up changed no result of the experiment, end to end".
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

TIMING_COLUMNS = ("time", "identifier_time", "wall_time", "seconds")
TIMING_TABLES = ("timings.csv", "timings_identification.csv")


def _same_value(u: object, v: object) -> bool:
    if isinstance(u, np.ndarray | list | tuple) or isinstance(v, np.ndarray | list | tuple):
        a, b = np.asarray(u), np.asarray(v)
        if a.dtype.kind == "f" and b.dtype.kind == "f":
            return np.array_equal(a, b, equal_nan=True)
        return a.shape == b.shape and bool(np.all(a == b))
    if pd.isna(u) and pd.isna(v):
        return True
    return bool(u == v)


def _same_frames(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    """Columns of a and b that differ (NaN == NaN), or why they cannot be compared."""
    if list(a.columns) != list(b.columns):
        return [f"columns {sorted(set(a.columns) ^ set(b.columns))}"]
    if len(a) != len(b):
        return [f"{len(a)} rows against {len(b)}"]
    bad = []
    for c in a.columns:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        if x.dtype.kind == "f" and y.dtype.kind == "f":
            same = np.array_equal(x, y, equal_nan=True)
        else:  # object columns may hold arrays (flags): element by element
            same = all(_same_value(u, v) for u, v in zip(x, y))
        if not same:
            bad.append(str(c))
    return bad


def compare(old: Path, new: Path) -> list[str]:
    """Differences between the reproductions in ``old`` and ``new`` (empty: the same)."""
    out = []
    pipes = sorted(p.name for p in (old / "identification").glob("*.parquet"))
    if pipes != sorted(p.name for p in (new / "identification").glob("*.parquet")):
        out.append("the two runs have different pipelines")
    for name in pipes:
        a = pd.read_parquet(old / "identification" / name).sort_values("episode_id")
        b = pd.read_parquet(new / "identification" / name).sort_values("episode_id")
        keep = [c for c in a.columns if c not in TIMING_COLUMNS]
        bad = _same_frames(a[keep].reset_index(drop=True),
                           b[[c for c in b.columns if c not in TIMING_COLUMNS]]
                           .reset_index(drop=True))
        out += [f"identification/{name}: {d}" for d in bad]
        print(f"identification/{name}: {len(a)} rows, {len(keep)} columns compared, "
              f"{len(bad)} differ")
    tables = sorted(p.name for p in (old / "tables").glob("*.csv"))
    n = 0
    for name in tables:
        if name in TIMING_TABLES:
            continue
        p = new / "tables" / name
        if not p.exists():
            out.append(f"tables/{name}: missing in {new}")
            continue
        n += 1
        out += [f"tables/{name}: {d}" for d in _same_frames(pd.read_csv(old / "tables" / name),
                                                            pd.read_csv(p))]
    print(f"tables: {n} compared (the timing tables left out)")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    a = ap.parse_args()
    diff = compare(a.old, a.new)
    for d in diff:
        print("DIFFERS", d)
    print("same results" if not diff else f"{len(diff)} differences")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
