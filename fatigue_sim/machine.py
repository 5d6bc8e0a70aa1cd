"""What machine a measurement ran on: CPU model, CPU count, numba's code target.

Wall-clock figures only compare on the same machine (the project's own benchmarks moved 1.6–2.2x
when its host changed from an Intel to an AMD EPYC Zen 3 VM, peers included, and back up on an
EPYC Zen 5 that reports the same model name), so every benchmark and
the reproduction report name the machine beside their timings. Standard library only; numba's
target is asked for only when numba is already imported (``fatigue-sim --help`` imports none).
"""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata
from pathlib import Path

#: The libraries whose CPU-dispatched or version-dependent arithmetic can move a result's last
#: bits: a seed gives the same bits on one machine with one set of these.
NUMERIC_LIBRARIES = ("numpy", "scipy", "numba", "llvmlite", "pandas", "pyarrow", "cma", "pymoo",
                     "gymnasium")


def cpu_model() -> str:
    """The CPU's model name, with its family and model numbers where the kernel gives them.

    From the first processor of ``/proc/cpuinfo`` on Linux (``"AMD EPYC (family 26, model 2)"``:
    a VM's model name alone may not tell a Zen 3 from a Zen 5); ``platform.processor()``
    elsewhere.
    """
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if not key and fields:
                break  # the end of the first processor's block
            fields.setdefault(key, value.strip())
    except OSError:
        pass
    name = fields.get("model name", "")
    if not name:
        return platform.processor() or platform.machine() or "unknown CPU"
    family, model = fields.get("cpu family", ""), fields.get("model", "")
    return f"{name} (family {family}, model {model})" if family and model else name


def numba_target() -> str | None:
    """The CPU name numba compiles for (``llvmlite``'s host CPU), if numba is imported."""
    if "numba" not in sys.modules:
        return None
    from llvmlite import binding

    return str(binding.get_host_cpu_name())


def machine_summary() -> dict[str, object]:
    """``{"cpu": model, "cpus": count, "numba_target": name or None}``."""
    return {"cpu": cpu_model(), "cpus": os.cpu_count() or 1, "numba_target": numba_target()}


def machine_line() -> str:
    """One line for a report: ``"AMD EPYC, 2 CPUs (numba target znver3)"``."""
    m = machine_summary()
    tail = f" (numba target {m['numba_target']})" if m["numba_target"] else ""
    return f"{m['cpu']}, {m['cpus']} CPUs{tail}"


def library_versions() -> dict[str, str]:
    """``{"python": "3.11.7", "numpy": "2.4.6", ...}`` for :data:`NUMERIC_LIBRARIES` (installed
    distributions' metadata; nothing is imported; a missing one is ``"not installed"``)."""
    out = {"python": platform.python_version()}
    for name in NUMERIC_LIBRARIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def library_line(versions: dict[str, str] | None = None) -> str:
    """One line for a report: ``"Python 3.11.7, numpy 2.4.6, scipy 1.17.1, ..."`` of
    ``versions`` (as :func:`library_versions` gives them; default: this process's)."""
    v = dict(versions if versions is not None else library_versions())
    return ", ".join([f"Python {v.pop('python', '?')}"] + [f"{k} {x}" for k, x in v.items()])


__all__ = ["NUMERIC_LIBRARIES", "cpu_model", "library_line", "library_versions", "machine_line",
           "machine_summary", "numba_target"]
