"""What machine a measurement ran on: CPU model, CPU count, numba's code target.

Wall-clock figures only compare on the same machine (the project's own benchmarks moved 1.6–2.2x
when its host changed from an Intel to an AMD EPYC VM, peers included), so every benchmark and
the reproduction report name the machine beside their timings. Standard library only; numba's
target is asked for only when numba is already imported (``fatigue-sim --help`` imports none).
"""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux; ``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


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


__all__ = ["cpu_model", "machine_line", "machine_summary", "numba_target"]
