"""SHA-256 of a campaign's sampled truth: compare two machines or library sets bit for bit.

    python scripts/check_truth_bits.py [CAMPAIGN]       # default: paper

Prints one digest per truth column (T_p, T_h, t_d, T_p,min, u_max over every episode) and the
machine and library versions. Equal digests on two installs mean the same ground truth; the
paper run on two hosts differed in T_p's last bits (docs/design-notes.md, issue 13 round 5),
and this is how the CPU-dispatch settings were ruled out there, e.g.
``NPY_DISABLE_CPU_FEATURES="AVX512F AVX512CD AVX512_SKX ..."`` or ``OPENBLAS_CORETYPE=Haswell``.
"""

from __future__ import annotations

import hashlib
import sys

import numpy as np

from fatigue_sim.campaign.presets import load_campaign
from fatigue_sim.dataset.truth import sample_episodes
from fatigue_sim.machine import library_line, machine_line


def main() -> int:
    cols = sample_episodes(load_campaign(sys.argv[1] if len(sys.argv) > 1 else "paper"))
    print(machine_line())
    print(library_line())
    for k in ("Tp", "Th", "td", "tp_min", "u_max"):
        a = np.ascontiguousarray(np.asarray(cols[k], dtype=np.float64))
        print(f"{k:7s} {hashlib.sha256(a.tobytes()).hexdigest()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
