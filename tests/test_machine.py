"""The machine a measurement ran on, as benchmarks and reports print it."""

from __future__ import annotations

import os
import subprocess
import sys

from fatigue_sim import machine


def test_summary_names_the_cpu_and_count():
    m = machine.machine_summary()
    assert isinstance(m["cpu"], str) and m["cpu"].strip()
    assert m["cpus"] == (os.cpu_count() or 1)
    line = machine.machine_line()
    assert line.startswith(f"{m['cpu']}, {m['cpus']} CPUs")


def test_cpu_model_reads_proc_cpuinfo_or_falls_back(monkeypatch, tmp_path):
    fake = tmp_path / "cpuinfo"
    fake.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\nflags\t: fpu\n")
    real = machine.Path

    monkeypatch.setattr(machine, "Path", lambda p: fake if p == "/proc/cpuinfo" else real(p))
    assert machine.cpu_model() == "Test CPU 9000"
    block = "processor\t: {}\ncpu family\t: {}\nmodel\t\t: {}\nmodel name\t: AMD EPYC\n"
    fake.write_text(block.format(0, 26, 2) + "\n" + block.format(1, 25, 1))
    assert machine.cpu_model() == "AMD EPYC (family 26, model 2)"  # the first processor's
    fake.write_text("processor\t: 0\n")  # no model name (some ARM kernels)
    assert machine.cpu_model()  # platform's answer, never empty
    monkeypatch.setattr(machine, "Path", lambda p: tmp_path / "missing")
    assert machine.cpu_model()


def test_numba_target_only_when_numba_is_loaded():
    code = ("import sys; from fatigue_sim import machine; a = machine.numba_target(); "
            "import numba; b = machine.numba_target(); "
            "print(a is None, isinstance(b, str) and len(b) > 0, 'numba target' in "
            "machine.machine_line())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["True", "True", "True"]


def test_library_versions_name_every_numeric_library():
    v = machine.library_versions()
    assert list(v) == ["python", *machine.NUMERIC_LIBRARIES]
    import numpy

    assert v["numpy"] == numpy.__version__  # from metadata, without importing anything new
    assert machine.library_line().startswith(f"Python {v['python']}, numpy {v['numpy']}")
