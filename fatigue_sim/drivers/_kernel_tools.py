"""Tools for numba code built on :mod:`fatigue_sim._kernels` (env and driver step kernels).

Numba's on-disk cache does not track calls into other files (the serial helpers of
``_kernels`` are compiled ``inline="always"`` into their callers), so :func:`drop_stale_cache`
removes a module's cached machine code when ``_kernels.py`` is newer than it.
"""

from __future__ import annotations

from pathlib import Path


def drop_stale_cache(module_file: str, *dependencies: str) -> None:
    """Delete numba cache files of ``module_file`` older than any of ``dependencies``."""
    try:
        here = Path(module_file)
        newest = max(Path(d).stat().st_mtime for d in dependencies)
        cache_dir = here.parent / "__pycache__"
        if not cache_dir.is_dir():
            return
        for f in cache_dir.glob(here.stem + ".*.nb[ic]"):
            try:
                if f.stat().st_mtime < newest:
                    f.unlink()
            except OSError:
                pass
    except (OSError, ValueError):
        pass
