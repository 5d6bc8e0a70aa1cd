"""The preview profile P_k(τ_j) of DESIGN.md §3.3, one definition for every caller.

In the non-rotating frame attached to the road point nearest the vehicle (station s_k, x-axis
along the road tangent), P_k(τ_j) is the lateral coordinate of the centreline point at station
s_k + u_k τ_j, on the grid τ_j = j Δτ, j = 0..M. The driver's f_p is P_k interpolated at τ = T_p
with Catmull-Rom (C¹), so costs are smooth in T_p. The simulator evaluates exactly these grid
points (only the four around T_p), so a profile computed here from a record's (s, u) reproduces the
simulator's numbers bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import _kernels as K
from ._validate import check_finite_array, check_scalar
from .road import Road


@dataclass(frozen=True)
class PreviewGrid:
    """Preview grid τ_j = j·dtau, j = 0..M with M·dtau = horizon (seconds).

    The preview time of a driver must lie in [dtau, horizon − 2·dtau] (the Catmull-Rom stencil).
    """

    dtau: float = 0.05
    horizon: float = 3.0

    def __post_init__(self) -> None:
        check_scalar("PreviewGrid.dtau", self.dtau, 0.0, 1.0, lo_open=True, unit="s")
        check_scalar("PreviewGrid.horizon", self.horizon, 4 * self.dtau, 20.0, unit="s")
        m = self.horizon / self.dtau
        if abs(m - round(m)) > 1e-9 * m:
            raise ValueError(f"PreviewGrid.horizon must be a multiple of dtau ({self.dtau:g} s), "
                             f"got {self.horizon:g} s")

    @property
    def M(self) -> int:
        """Index of the last grid point."""
        return int(round(self.horizon / self.dtau))

    @property
    def taus(self) -> np.ndarray:
        """Grid times τ_j [s] (computed as j * dtau, as the kernels do)."""
        return np.arange(self.M + 1) * self.dtau

    @property
    def tp_range(self) -> tuple[float, float]:
        """Allowed preview times [s]."""
        return self.dtau, (self.M - 2) * self.dtau

    def check_tp(self, Tp: float, name: str = "Tp") -> None:
        lo, hi = self.tp_range
        if not (lo - 1e-12 <= Tp <= hi + 1e-12):
            raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] s for the preview grid "
                             f"(dtau = {self.dtau:g} s, horizon = {self.horizon:g} s), got {Tp:g}")


def preview_profile(road: Road, s: Any, u: Any, grid: PreviewGrid | None = None) -> np.ndarray:
    """P_k(τ_j) [m] for stations ``s`` [m] and speeds ``u`` [m/s]; shape (..., M+1)."""
    grid = grid or PreviewGrid()
    s = check_finite_array("s", s)
    u = check_finite_array("u", u)
    s, u = np.broadcast_arrays(s, u)
    shape = s.shape
    sf = np.ascontiguousarray(s.ravel(), dtype=float)
    uf = np.ascontiguousarray(u.ravel(), dtype=float)
    out = np.empty((sf.size, grid.M + 1))
    RX, RY, RTX, RTY, _ = road.table[:5]
    K.preview_profile_many(RX, RY, RTX, RTY, 0, road.n_knots, road.ds, sf, uf, grid.dtau,
                           grid.M, out)
    return out.reshape((*shape, grid.M + 1))


def interpolate_profile(P: Any, Tp: float, grid: PreviewGrid | None = None) -> np.ndarray:
    """f_p = P(T_p) by Catmull-Rom along the last axis of a profile array."""
    grid = grid or PreviewGrid()
    grid.check_tp(Tp)
    P = np.asarray(P, dtype=float)
    q = Tp / grid.dtau
    j = int(q)
    t = q - j
    p0, p1, p2, p3 = (np.ascontiguousarray(P[..., j + o]) for o in (-1, 0, 1, 2))
    return K.catmull_rom(p0, p1, p2, p3, t)


__all__ = ["PreviewGrid", "interpolate_profile", "preview_profile"]
