"""Stale numba cache files are dropped wherever numba keeps them (also with NUMBA_CACHE_DIR)."""

import os

import numba
import pytest

from fatigue_sim import _kernels as K


@pytest.mark.parametrize("user_dir", [False, True])
def test_stale_cache_files_are_dropped_where_numba_keeps_them(tmp_path, monkeypatch, user_dir):
    src = tmp_path / "pkg"
    src.mkdir()
    mod, dep = src / "mod.py", src / "dep.py"
    mod.write_text("x = 1\n")
    dep.write_text("y = 1\n")
    if user_dir:  # NUMBA_CACHE_DIR: numba's UserProvidedCacheLocator puts the files there
        monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "numba_cache"))
    dirs = K.numba_cache_dirs(str(mod))
    where = dirs[1] if user_dir else dirs[0]
    assert (where.parent == tmp_path / "numba_cache") == user_dir
    where.mkdir(parents=True, exist_ok=True)
    old = where / "mod.kernel-10.py311.nbi"
    new = where / "mod.kernel-10.py311.1.nbc"
    other = where / "dep.kernel-3.py311.nbi"  # another module's file: not ours to drop
    for f in (old, new, other):
        f.write_bytes(b"")
    t = dep.stat().st_mtime
    os.utime(old, (t - 100, t - 100))
    os.utime(other, (t - 100, t - 100))
    os.utime(new, (t + 100, t + 100))
    K.drop_stale_cache(str(mod), str(dep))
    assert not old.exists() and new.exists() and other.exists()
