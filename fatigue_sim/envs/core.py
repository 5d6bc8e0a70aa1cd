"""The batched core shared by the single and the vector env: state arrays over rows.

One row of :class:`EnvCore`'s arrays is one environment; the step kernels of
:mod:`fatigue_sim.envs._step` advance any set of rows. The single env is the one-row case, so a
vector env's sub-env and a single env agree bit for bit. Rows whose plant is a
:class:`~fatigue_sim.complex_vehicle.ComplexVehicle` are advanced by the kernels of
:mod:`fatigue_sim.envs._step_complex` instead (their arrays are allocated when the first complex
car appears, so an env of linear cars runs exactly the code it ran before).
"""

from __future__ import annotations

import functools
import itertools
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from .. import _complex_kernels as CK
from ..complex_vehicle import ComplexVehicle
from ..road import Road
from ..simulate_complex import SPEED_FLOOR
from . import _step as S
from . import _step_complex as SC
from .scenario import Scenario
from .settings import EnvSettings

SPEED_CACHE_SIZE = 64


@functools.lru_cache(maxsize=SPEED_CACHE_SIZE)
def road_speed_steps(road: Road, s0: float, n: int, dt: float) -> tuple[np.ndarray, float]:
    """u(t_k), k = 0..n, of the road's default profile driven from ``s0`` (read-only), and
    its maximum."""
    u = road.speed_schedule(n * dt, dt, s0).u
    if len(u) != n + 1:  # round(n*dt/dt) == n always in practice; keep the length exact
        u = np.concatenate((u, np.full(max(n + 1 - len(u), 0), u[-1])))[: n + 1]
    u = np.ascontiguousarray(u, dtype=np.float64)
    u.setflags(write=False)
    return u, float(u.max())


class RoadPool:
    """Concatenated road tables ``(x, y, tx, ty, κ, section)`` for the kernels; each road is
    added once and the table is rebuilt only when a new road appears."""

    def __init__(self) -> None:
        self.roads: list[Road] = []
        self.offsets: list[int] = []
        self._index: dict[int, int] = {}
        self._size = 0
        self._table: tuple[np.ndarray, ...] = tuple(np.zeros(0) for _ in range(6))
        self._dirty = False

    def add(self, road: Road) -> tuple[int, int, float, float]:
        idx = self._index.get(id(road))
        if idx is None or self.roads[idx] is not road:
            idx = len(self.roads)
            self.roads.append(road)
            self.offsets.append(self._size)
            self._index[id(road)] = idx
            self._size += road.n_knots
            self._dirty = True
        return self.offsets[idx], road.n_knots, road.ds, road.length

    @property
    def table(self) -> tuple[np.ndarray, ...]:
        """(RX, RY, RTX, RTY, RK, RS): contiguous knot arrays of all roads."""
        if self._dirty:
            blocks = []
            for road in self.roads:
                x, y, tx, ty, kap, sec = road.table
                blocks.append(np.vstack((x, y, tx, ty, kap, sec.astype(np.float64))))
            tab = np.ascontiguousarray(np.hstack(blocks))
            self._table = tuple(tab[i] for i in range(6))
            self._dirty = False
        return self._table

    def __len__(self) -> int:
        return len(self.roads)


class SpeedPool:
    """The rows' speed profiles u(t_k), k = 0..length-1, in one float64 table ``data``.

    Row b reads u(t_k) at ``data[UI[b, 0] + k * UI[b, 1]]`` (:func:`._step.speed_at`): a
    profile is ``length`` entries with stride 1, a constant speed one entry with stride 0.
    Read-only arrays (the cached road profiles of :func:`road_speed_steps`) are stored once and
    shared by every row that drives them (kept alive, keyed by identity), constants once per
    value; any other array is copied. So a reset copies nothing in the usual case, and the
    kernels read a few shared profiles instead of one 48-kB row per sub-env. When the table is
    full it is rebuilt with the profiles the rows still use (at least twice their size), so
    its size stays within a few times what the rows use.
    """

    def __init__(self, n_rows: int, length: int) -> None:
        self.length = int(length)
        self.UI = np.zeros((n_rows, 2), dtype=np.int64)
        self.data = np.zeros(max(4 * self.length, 64))
        self.size = 0
        self._entries: dict[Any, tuple[int, int, Any]] = {}  # key -> (offset, size, kept object)
        self._row_key: list[Any] = [None] * n_rows
        self._uid = itertools.count()

    def set_row(self, b: int, U: float | np.ndarray) -> None:
        """Row b drives ``U``: a float [m/s] or an array of ``length`` speeds."""
        if isinstance(U, float):
            key: Any = ("c", U.hex())
            values = np.array([U])
            stride = 0
        else:
            values = np.ascontiguousarray(U, dtype=np.float64)
            if values.shape != (self.length,):
                raise ValueError(f"a speed profile must have {self.length} entries, got "
                                 f"shape {values.shape}")
            key = ("a", id(U)) if not U.flags.writeable else ("u", next(self._uid))
            stride = 1
        entry = self._entries.get(key)
        if entry is None:
            self._row_key[b] = None  # this row's old profile is no longer needed
            off = self._append(values)
            entry = (off, values.size, U if key[0] == "a" else None)
            self._entries[key] = entry
        self._row_key[b] = key
        self.UI[b, 0] = entry[0]
        self.UI[b, 1] = stride

    def _append(self, values: np.ndarray) -> int:
        m = values.size
        if self.size + m > self.data.size:
            self._rebuild(m)
        off = self.size
        self.data[off: off + m] = values
        self.size += m
        return off

    def _rebuild(self, extra: int) -> None:
        """A new table holding the profiles some row uses, with room for ``extra`` more."""
        live = {k for k in self._row_key if k is not None}
        used = sum(self._entries[k][1] for k in live)
        cap = max(self.data.size, 2 * (used + extra), 64)
        data = np.zeros(cap)
        entries: dict[Any, tuple[int, int, Any]] = {}
        pos = 0
        for k in live:
            off, m, keep = self._entries[k]
            data[pos: pos + m] = self.data[off: off + m]
            entries[k] = (pos, m, keep)
            pos += m
        for b, k in enumerate(self._row_key):
            if k is not None:
                self.UI[b, 0] = entries[k][0]
        self.data = data  # a new array: kernels already running keep the old one
        self.size = pos
        self._entries = entries

    def row(self, b: int) -> np.ndarray:
        """u(t_k), k = 0..length-1, of row b (a copy)."""
        off, stride = self.UI[b]
        return self.data[off + np.arange(self.length) * stride]


class EnvCore:
    """State of n environments as arrays over rows, stepped by the kernels of :mod:`._step`."""

    def __init__(self, n: int, settings: EnvSettings) -> None:
        self.n = n
        self.set = settings
        self.pool = RoadPool()
        self.RI = np.zeros((n, 2), dtype=np.int64)
        self.RF = np.ones((n, 2))
        self.VP = np.zeros((n, 7))
        self.speeds = SpeedPool(n, settings.n_phys + 1)
        self.ST = np.zeros((n, S.N_ST))
        self.IST = np.zeros((n, S.N_IST), dtype=np.int64)
        self.INIT = np.zeros((n, 3))
        self.CFG = settings.cfg_array()
        self.LO, self.HI = settings.bounds()
        self.OBS = np.zeros((n, settings.layout.obs_dim), dtype=settings.dtype)
        self.INFO = np.zeros((S.N_INFO, n))  # INFO[i, b]: key i of row b
        self.REW = np.zeros(n)
        self.TERM = np.zeros(n, dtype=np.bool_)
        self.TRUNC = np.zeros(n, dtype=np.bool_)
        self.ACT = np.zeros(n)
        self.scenarios: list[Scenario | None] = [None] * n
        self._bounds: dict[int, list[int]] = {}
        # complex rows (allocated with the first ComplexVehicle): CX marks them; PC, SPIN, ZC,
        # ZC0 and XINFO as the kernels of _step_complex take them
        self.CX: np.ndarray | None = None
        self.PC = self.SPIN = self.ZC = self.ZC0 = self.XINFO = np.zeros((0, 0))

    def _complex_arrays(self) -> np.ndarray:
        if self.CX is None:
            n = self.n
            self.CX = np.zeros(n, dtype=np.bool_)
            self.PC = np.zeros((n, CK.N_PARAMS))
            self.SPIN = np.zeros(n)
            self.ZC = np.zeros((n, SC.NZ_MAX))
            self.ZC0 = np.zeros((n, SC.NZ_MAX))
            self.XINFO = np.zeros((n, SC.N_XINFO))
        return self.CX

    def is_complex(self, b: int) -> bool:
        """Whether row b's plant is a ComplexVehicle."""
        return self.CX is not None and bool(self.CX[b])

    def set_scenario(self, b: int, sc: Scenario) -> None:
        st = self.set
        road, veh = sc.road, sc.vehicle
        n_phys, dt = st.n_phys, st.dt
        if sc.speed is None:
            U, umax = road_speed_steps(road, sc.s0, n_phys, dt)
        elif isinstance(sc.speed, np.ndarray):
            arr = sc.speed
            U = arr[: n_phys + 1] if arr.size >= n_phys + 1 else np.concatenate(
                (arr, np.full(n_phys + 1 - arr.size, arr[-1])))
            umax = float(U.max())
        else:
            U = umax = float(sc.speed)
        if umax > st.max_speed:
            raise ValueError(f"speed must be <= max_speed = {st.max_speed:g} m/s, "
                             f"got {umax:g}")
        u0 = U if isinstance(U, float) else float(U[0])
        if isinstance(veh, ComplexVehicle):
            # its validity range, for the reference speeds its controller follows
            veh.check_speed(U, name="speed" if sc.speed is not None else
                            f"speed (the road's profile from s0 = {sc.s0:g} m)")
        else:
            veh.check_speed(umax)
        if not 0.0 <= sc.s0 < road.length:
            raise ValueError(f"s0 must be in [0, {road.length:g}) m (the road's length), "
                             f"got {sc.s0:g}")
        need = sc.s0 + u0 * st.preview.horizon
        if need >= road.length:
            raise ValueError(f"road too short to start: the preview from s0 = {sc.s0:g} m at "
                             f"{u0:g} m/s reaches {need:.1f} m, road has "
                             f"{road.length:.1f} m")
        if len(self.pool) > max(64, 2 * self.n):  # drop roads no row uses any more
            self.scenarios[b] = None
            old = self.pool
            self.pool = RoadPool()
            for i, other in enumerate(self.scenarios):
                if other is not None:
                    self.RI[i, 0] = self.pool.add(other.road)[0]
            del old
        off, nk, ds, length = self.pool.add(road)
        RI, RF = self.RI, self.RF  # scalar stores: a tuple assignment to a row costs ~1 us
        RI[b, 0] = off
        RI[b, 1] = nk
        RF[b, 0] = ds
        RF[b, 1] = length
        if isinstance(veh, ComplexVehicle):
            cx = self._complex_arrays()
            if not cx[b] or self.scenarios[b] is None or self.scenarios[b].vehicle is not veh:
                self.PC[b] = veh.packed()
                self.SPIN[b] = veh.spin_rate_constant()
            z0 = veh.trim(u0)
            self.ZC0[b] = 0.0
            self.ZC0[b, : z0.size] = z0
            cx[b] = True
        else:
            if self.CX is not None and self.CX[b]:
                self.CX[b] = False
                self.XINFO[b] = 0.0
            if self.scenarios[b] is None or self.scenarios[b].vehicle is not veh:
                self.VP[b] = veh.packed()
        self.speeds.set_row(b, U)
        INIT = self.INIT
        INIT[b, 0] = sc.s0
        INIT[b, 1] = sc.y0
        INIT[b, 2] = sc.heading0
        self.scenarios[b] = sc

    def reset_rows(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows, dtype=np.int64)
        lin = rows
        if self.CX is not None:
            cx = self.CX[rows]
            lin = rows[~cx]
            if cx.any():
                SC.reset_rows(rows[cx], *self.pool.table, self.RI, self.RF, *self.speeds_args(),
                              self.ST, self.IST, self.INIT, self.CFG, self.LO, self.HI, self.OBS,
                              self.INFO, self.PC, self.ZC, self.ZC0, self.XINFO)
            if not lin.size:
                return
        S.reset_rows(lin, *self.pool.table, self.RI, self.RF, self.VP, *self.speeds_args(),
                     self.ST, self.IST, self.INIT, self.CFG, self.LO, self.HI, self.OBS, self.INFO)

    def step(self, live: np.ndarray, threads: int) -> None:
        """Step the live rows in ``threads`` chunks (the calling thread runs the first; the
        kernels release the GIL, so on a busy machine the chunks just run one after the
        other). Complex rows are stepped by their own kernel (the masks split the rows)."""
        if self.CX is None or not self.CX.any():
            self._run(S.step_range, live, self.args(), threads)
            return
        lin = live & ~self.CX
        if lin.any():
            self._run(S.step_range, lin, self.args(), threads)
        cpx = live & self.CX
        if cpx.any():
            self._run(SC.step_range, cpx, self.complex_args(), threads)

    def _run(self, kernel: Any, live: np.ndarray, args: tuple[Any, ...], threads: int) -> None:
        if threads <= 1:
            kernel(0, self.n, live, *args)
            return
        bounds = self._bounds.get(threads)
        if bounds is None:
            bounds = self._bounds[threads] = [int(x) for x in
                                              np.linspace(0, self.n, threads + 1)]
        pool = _THREADS.get(threads - 1)
        futs = [pool.submit(kernel, lo, hi, live, *args)
                for lo, hi in itertools.pairwise(bounds[1:])]
        kernel(0, bounds[1], live, *args)
        for f in futs:
            f.result()

    def speeds_args(self) -> tuple[np.ndarray, np.ndarray]:
        """(UP, UI): the speed pool as the kernels take it."""
        return self.speeds.data, self.speeds.UI

    def args(self) -> tuple[Any, ...]:
        return (*self.pool.table, self.RI, self.RF, self.VP, *self.speeds_args(), self.ST,
                self.IST, self.ACT, self.CFG, self.LO, self.HI, self.OBS, self.INFO, self.REW,
                self.TERM, self.TRUNC)

    def complex_args(self) -> tuple[Any, ...]:
        """The arguments after (lo, hi, active) of :func:`_step_complex.step_range`."""
        return (*self.pool.table, self.RI, self.RF, *self.speeds_args(), self.ST, self.IST,
                self.ACT, self.CFG, self.LO, self.HI, self.OBS, self.INFO, self.REW, self.TERM,
                self.TRUNC, self.PC, self.SPIN, self.ZC, self.XINFO, SPEED_FLOOR)

    def kernel_and_args(self, b: int) -> tuple[Any, tuple[Any, ...]]:
        """(step kernel, its arguments after (lo, hi, active)) for row b's plant."""
        if self.is_complex(b):
            return SC.step_range, self.complex_args()
        return S.step_range, self.args()


class _SharedThreads:
    """A process-wide thread pool for the chunks, grown on demand (a larger pool replaces it)."""

    def __init__(self) -> None:
        self.pool: ThreadPoolExecutor | None = None
        self.size = 0

    def get(self, workers: int) -> ThreadPoolExecutor:
        if self.pool is None or self.size < workers:
            self.pool = ThreadPoolExecutor(max_workers=workers,
                                           thread_name_prefix="fatigue_sim_env")
            self.size = workers
        return self.pool


_THREADS = _SharedThreads()


__all__ = ["EnvCore", "RoadPool", "SpeedPool", "road_speed_steps"]
