"""Tools for numba code built on :mod:`fatigue_sim._kernels` (used by the env and driver steps).

:func:`inlined` gives the kernels of :mod:`fatigue_sim._kernels`, unchanged, compiled for
inlining into the env step.

A numba function that calls another compiled function pays a call with every array exploded
into its fields; in the env step (hundreds of calls per sub-env per step, 1024 sub-envs) that
was about a quarter of the time. :func:`inlined` re-wraps the very same Python functions — the
same code objects, so the same arithmetic and no second implementation — with numba's
``inline="always"``, their calls to one another rebound to the inlined versions. Without
``fastmath`` inlining changes no result: the env reproduces ``simulate`` bit for bit
(``tests/test_rollout.py``).

Numba's on-disk cache does not track calls into other files, so :func:`drop_stale_cache`
removes a module's cached machine code when ``_kernels.py`` is newer than it.
"""

from __future__ import annotations

import types
from pathlib import Path
from typing import Any

from numba import njit

_CACHE: dict[int, Any] = {}


def _is_dispatcher(obj: Any) -> bool:
    return hasattr(obj, "py_func") and hasattr(obj, "targetoptions")


def _inline_copy(disp: Any) -> Any:
    key = id(disp)
    if key in _CACHE:
        return _CACHE[key]
    py = disp.py_func
    glb = dict(py.__globals__)
    for name in py.__code__.co_names:
        val = glb.get(name)
        if _is_dispatcher(val) and val is not disp and not val.targetoptions.get("parallel"):
            glb[name] = _inline_copy(val)
    func = types.FunctionType(py.__code__, glb, py.__name__, py.__defaults__, py.__closure__)
    func.__qualname__ = py.__qualname__
    func.__doc__ = py.__doc__
    out = njit(inline="always", nogil=True)(func)
    _CACHE[key] = out
    return out


def inlined(module: types.ModuleType) -> types.ModuleType:
    """A namespace with ``module``'s serial numba functions as inlinable copies (constants and
    other attributes as they are)."""
    ns = types.ModuleType(module.__name__ + "._inlined")
    for name, val in vars(module).items():
        if name.startswith("__"):
            continue
        if _is_dispatcher(val) and not val.targetoptions.get("parallel"):
            val = _inline_copy(val)
        setattr(ns, name, val)
    return ns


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
