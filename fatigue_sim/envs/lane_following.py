"""``fatigue_sim/LaneFollowing-v0``: the agent drives the paper's driver–vehicle–road loop.

The agent is the driver: it sees what the paper's preview-follower senses (DESIGN.md §3.3) and
sets the steering-wheel angle. Dynamics, sensing and the preview profile are those of
:func:`fatigue_sim.simulate` — the step kernels call :mod:`fatigue_sim._kernels` — so the
preview-follower rolled out in this env reproduces ``simulate`` (``tests/test_env_consistency``).
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numba
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding as gym_seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._validate import check_choice, check_int, check_scalar
from ..drivers.protocol import DTYPES, ObservationLayout
from ..preview import PreviewGrid
from ..road import PRESET_NAMES, Road
from ..vehicle import VehicleParams, vehicle_variant, vehicle_variants
from . import _step as S

ENV_ID = "fatigue_sim/LaneFollowing-v0"
MAX_SPEED = 40.0  # m/s, the paper's limit
OPTION_KEYS = ("road", "road_seed", "vehicle", "speed", "s0", "y0", "heading0")
N_DRAWS = 7  # uniforms drawn at every reset: road, road seed, vehicle, speed, y0, ψ0, s0
INFO_KEYS = S.INFO_KEYS
PARALLEL_MIN_ENVS = 256


@dataclass(frozen=True)
class RewardConfig:
    """Lane-keeping reward per environment step.

    ``r = alive − offset_weight · mean_sub[(y / half_width)²]
    − rate_weight · (Δδ_sw / (T · rate_ref))²``, with y the lateral offset after each physics
    sub-step of the step, Δδ_sw the change of the steering-wheel angle from the previous step
    [rad], T = dt · action_repeat [s] and ``rate_ref`` [rad/s] a reference steering rate. Inside
    the road the offset term is in [0, 1], so with ``alive = 1`` every step on the road earns a
    non-negative lane-keeping reward (no incentive to end the episode).
    """

    alive: float = 1.0
    offset_weight: float = 1.0
    rate_weight: float = 0.01
    rate_ref: float = 1.0

    def __post_init__(self) -> None:
        check_scalar("RewardConfig.alive", self.alive, -100.0, 100.0)
        check_scalar("RewardConfig.offset_weight", self.offset_weight, 0.0, 100.0)
        check_scalar("RewardConfig.rate_weight", self.rate_weight, 0.0, 100.0)
        check_scalar("RewardConfig.rate_ref", self.rate_ref, 0.0, 100.0, lo_open=True,
                     unit="rad/s")


@dataclass(frozen=True)
class Scenario:
    """The choices of one episode (after the random draws and the reset options)."""

    road: Road
    vehicle: VehicleParams
    speed: Any  # None (road profile), float [m/s] or 1-D array of u(t_k)
    s0: float
    y0: float
    heading0: float
    road_seed: int | None = None


# --------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EnvSettings:
    """Validated constructor settings shared by the single and the vector env."""

    dt: float = 0.01
    action_repeat: int = 1
    duration: float = 60.0
    dtype: str = "float32"
    half_width: float = 3.5
    max_steering: float = 4.0
    max_speed: float = MAX_SPEED
    max_lateral_accel: float = 15.0
    max_heading_error: float = math.pi / 2
    preview: PreviewGrid = field(default_factory=PreviewGrid)
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        check_scalar("dt", self.dt, 0.0, 0.1, lo_open=True, unit="s")
        object.__setattr__(self, "dt", float(self.dt))
        check_int("action_repeat", self.action_repeat, 1, 1000)
        check_scalar("duration", self.duration, 0.0, 1e5, lo_open=True, unit="s")
        if self.max_steps < 1:
            raise ValueError(f"duration must be at least one step ({self.step_period:g} s), "
                             f"got {self.duration:g}")
        try:
            dt_name = str(np.dtype(self.dtype))
        except TypeError:
            dt_name = str(self.dtype)
        if dt_name not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")
        object.__setattr__(self, "dtype", dt_name)
        check_scalar("half_width", self.half_width, 0.0, 20.0, lo_open=True, unit="m")
        check_scalar("max_steering", self.max_steering, 0.0, 20.0, lo_open=True, unit="rad")
        check_scalar("max_speed", self.max_speed, 1.0, MAX_SPEED, unit="m/s")
        check_scalar("max_lateral_accel", self.max_lateral_accel, 0.0, 1e3, lo_open=True,
                     unit="m/s^2")
        check_scalar("max_heading_error", self.max_heading_error, 0.0, math.pi, lo_open=True,
                     unit="rad")
        if not isinstance(self.preview, PreviewGrid):
            raise ValueError("preview must be a PreviewGrid")
        if not isinstance(self.reward, RewardConfig):
            raise ValueError("reward must be a RewardConfig")

    @property
    def step_period(self) -> float:
        return self.dt * self.action_repeat

    @property
    def max_steps(self) -> int:
        return int(round(self.duration / self.step_period))

    @property
    def n_phys(self) -> int:
        return self.max_steps * self.action_repeat

    @property
    def layout(self) -> ObservationLayout:
        return ObservationLayout(dt=self.dt, action_repeat=self.action_repeat,
                                 preview=self.preview, max_steering=self.max_steering,
                                 dtype=self.dtype)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite observation bounds (float64 values exactly representable in ``dtype``)."""
        hw, um = self.half_width, self.max_speed
        hi = np.concatenate((
            [2.0 * hw, um, 30.0, math.pi, math.pi, um, self.max_steering],
            um * self.preview.taus + 1.0))
        lo = -hi
        lo[5] = 0.0
        dt = np.dtype(self.dtype)
        return lo.astype(dt).astype(np.float64), hi.astype(dt).astype(np.float64)

    def cfg_array(self) -> np.ndarray:
        cfg = np.zeros(S.N_CFG)
        cfg[S.CFG_DT] = self.dt
        cfg[S.CFG_DTAU] = self.preview.dtau
        cfg[S.CFG_M] = self.preview.M
        cfg[S.CFG_REPEAT] = self.action_repeat
        cfg[S.CFG_HALF_WIDTH] = self.half_width
        cfg[S.CFG_MAX_STEPS] = self.max_steps
        cfg[S.CFG_W_OFFSET] = self.reward.offset_weight
        cfg[S.CFG_W_RATE] = self.reward.rate_weight
        cfg[S.CFG_RATE_REF] = self.reward.rate_ref
        cfg[S.CFG_HORIZON] = self.preview.horizon
        cfg[S.CFG_ALIVE] = self.reward.alive
        cfg[S.CFG_MAX_AY] = self.max_lateral_accel
        cfg[S.CFG_COS_MAX_HE] = math.cos(self.max_heading_error)
        return cfg


# --------------------------------------------------------------------------------------------
# scenario resolution (road, vehicle, speed) — cached, validated
# --------------------------------------------------------------------------------------------
_ROAD_CACHE: OrderedDict[Any, Road] = OrderedDict()
_ROAD_CACHE_SIZE = 32


def _cached_road(key: Any, make: Any) -> Road:
    road = _ROAD_CACHE.get(key)
    if road is None:
        road = make()
        _ROAD_CACHE[key] = road
        while len(_ROAD_CACHE) > _ROAD_CACHE_SIZE:
            _ROAD_CACHE.popitem(last=False)
    else:
        _ROAD_CACHE.move_to_end(key)
    return road


def _is_choice_list(spec: Any) -> bool:
    return isinstance(spec, list | tuple)


def resolve_road(spec: Any, road_seed: int | None, z_choice: float, z_seed: float,
                 n_road_seeds: int | None = None) -> tuple[Road, int | None]:
    """A Road from a spec: Road, preset name, road JSON text or path, dict, or a list of them.

    A preset without ``road_seed`` gets the seed floor(z_seed · n_road_seeds) (n_road_seeds
    None: 2³¹).
    """
    if _is_choice_list(spec):
        if not spec:
            raise ValueError("road must not be an empty list")
        spec = spec[min(int(z_choice * len(spec)), len(spec) - 1)]
    if isinstance(spec, Road):
        return spec, None
    if isinstance(spec, str | os.PathLike):
        text = str(spec)
        if text in PRESET_NAMES:
            pool = 2**31 if n_road_seeds is None else n_road_seeds
            seed = min(int(z_seed * pool), pool - 1) if road_seed is None else check_int(
                "road_seed", road_seed, 0)
            return _cached_road(("preset", text, seed), lambda: Road.preset(text, seed=seed)), seed
        if text.lstrip().startswith("{"):
            return _cached_road(("json", text), lambda: Road.from_json(text)), None
        path = Path(text)
        if path.suffix == ".json" or path.is_file():
            if not path.is_file():
                raise ValueError(f"road JSON file not found: {path}")
            content = path.read_text()
            return _cached_road(("json", content), lambda: Road.from_json(content)), None
        raise ValueError(f"road must be a Road, one of {', '.join(PRESET_NAMES)}, road JSON text "
                         f"or a .json path, or a list of those; got {spec!r}")
    if isinstance(spec, dict):
        text = json.dumps(spec, sort_keys=True)
        return _cached_road(("json", text), lambda: Road.from_dict(spec)), None
    raise ValueError(f"road must be a Road, a preset name, road JSON, a dict or a list of those; "
                     f"got {type(spec).__name__}")


_VARIANTS: tuple[VehicleParams, ...] = ()


def _variants() -> tuple[VehicleParams, ...]:
    global _VARIANTS
    if not _VARIANTS:
        _VARIANTS = vehicle_variants()
    return _VARIANTS


def resolve_vehicle(spec: Any, z: float) -> VehicleParams:
    """VehicleParams, a variant name or row number, ``"random"`` (uniform over the 14
    variants of DESIGN.md §3.2) or a list of those (uniform choice)."""
    if _is_choice_list(spec):
        if not spec:
            raise ValueError("vehicle must not be an empty list")
        spec = spec[min(int(z * len(spec)), len(spec) - 1)]
    if isinstance(spec, VehicleParams):
        return spec
    variants = _variants()
    if spec == "random":
        return variants[min(int(z * len(variants)), len(variants) - 1)]
    if isinstance(spec, str):
        for v in variants:
            if v.name == spec:
                return v
    if isinstance(spec, str) or (isinstance(spec, int | np.integer) and not isinstance(spec, bool)):
        return vehicle_variant(spec)  # an index, or an error naming the valid variants
    raise ValueError(f"vehicle must be VehicleParams, a variant name or index, 'random' or a list "
                     f"of those; got {spec!r}")


def resolve_speed(spec: Any, z: float, max_speed: float) -> Any:
    """None (road profile), a constant [m/s], a (low, high) range drawn uniformly per episode,
    or a 1-D array of u(t_k) (held at its last value when shorter than the episode)."""
    if spec is None:
        return None
    if isinstance(spec, np.ndarray) and spec.ndim == 1:
        arr = np.asarray(spec, dtype=np.float64)
        if arr.size == 0 or not np.all(np.isfinite(arr)):
            raise ValueError("speed array must be non-empty and finite")
        if arr.min() < 1.0 or arr.max() > max_speed:
            raise ValueError(f"speed must be in [1, {max_speed:g}] m/s, got "
                             f"[{arr.min():g}, {arr.max():g}]")
        return arr
    if isinstance(spec, list | tuple):
        if len(spec) != 2:
            raise ValueError(f"speed range must be (low, high), got {spec!r}")
        lo = check_scalar("speed low", spec[0], 1.0, max_speed, unit="m/s")
        hi = check_scalar("speed high", spec[1], lo, max_speed, unit="m/s")
        return lo + z * (hi - lo)
    return check_scalar("speed", spec, 1.0, max_speed, unit="m/s")


class _SpeedCache:
    """u(t_k), k = 0..n_phys, per (road, s0) for the road's default profile."""

    def __init__(self, size: int = 64) -> None:
        self._d: OrderedDict[Any, tuple[Road, np.ndarray, float]] = OrderedDict()
        self._size = size

    def profile(self, road: Road, s0: float, n: int, dt: float) -> tuple[np.ndarray, float]:
        """u(t_k) and its maximum."""
        key = (id(road), s0, n, dt)
        hit = self._d.get(key)
        if hit is not None and hit[0] is road:
            self._d.move_to_end(key)
            return hit[1], hit[2]
        u = road.speed_schedule(n * dt, dt, s0).u
        if len(u) != n + 1:  # round(n*dt/dt) == n always in practice; keep the length exact
            u = np.concatenate((u, np.full(max(n + 1 - len(u), 0), u[-1])))[: n + 1]
        u = np.ascontiguousarray(u, dtype=np.float64)
        u.setflags(write=False)
        umax = float(u.max())
        self._d[key] = (road, u, umax)
        while len(self._d) > self._size:
            self._d.popitem(last=False)
        return u, umax


class _RoadPool:
    """Concatenated road tables ``RT[(x, y, tx, ty, κ, section), k]`` for the kernels; each
    road is added once and the table is rebuilt only when a new road appears."""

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


# --------------------------------------------------------------------------------------------
# the batched core shared by both envs
# --------------------------------------------------------------------------------------------
class _Core:
    """State of n environments as arrays over rows, stepped by the kernels of :mod:`._step`."""

    def __init__(self, n: int, settings: EnvSettings) -> None:
        self.n = n
        self.set = settings
        self.pool = _RoadPool()
        self.speed_cache = _SpeedCache()
        self.RI = np.zeros((n, 2), dtype=np.int64)
        self.RF = np.ones((n, 2))
        self.VP = np.zeros((n, 7))
        self.U = np.zeros((n, settings.n_phys + 1))
        self.ST = np.zeros((n, S.N_ST))
        self.IST = np.zeros((n, S.N_IST), dtype=np.int64)
        self.INIT = np.zeros((n, 3))
        self.CFG = settings.cfg_array()
        self.LO, self.HI = settings.bounds()
        self.OBS = np.zeros((n, settings.layout.obs_dim), dtype=settings.dtype)
        self.INFO = np.zeros((n, S.N_INFO))
        self.REW = np.zeros(n)
        self.TERM = np.zeros(n, dtype=np.bool_)
        self.TRUNC = np.zeros(n, dtype=np.bool_)
        self.ACT = np.zeros(n)
        self.scenarios: list[Scenario | None] = [None] * n
        self._bounds: dict[int, list[int]] = {}

    def set_scenario(self, b: int, sc: Scenario) -> None:
        st = self.set
        road, veh = sc.road, sc.vehicle
        n_phys, dt = st.n_phys, st.dt
        if sc.speed is None:
            U, umax = self.speed_cache.profile(road, sc.s0, n_phys, dt)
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
        veh.check_speed(umax)
        u0 = U if isinstance(U, float) else float(U[0])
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
            self.pool = _RoadPool()
            for i, other in enumerate(self.scenarios):
                if other is not None:
                    self.RI[i, 0] = self.pool.add(other.road)[0]
            del old
        off, nk, ds, length = self.pool.add(road)
        self.RI[b] = (off, nk)
        self.RF[b] = (ds, length)
        if self.scenarios[b] is None or self.scenarios[b].vehicle is not veh:
            self.VP[b] = veh.packed()
        self.U[b] = U
        self.INIT[b] = (sc.s0, sc.y0, sc.heading0)
        self.scenarios[b] = sc

    def reset_rows(self, rows: np.ndarray) -> None:
        S.reset_rows(np.asarray(rows, dtype=np.int64), *self.pool.table, self.RI, self.RF, self.VP,
                     self.U, self.ST, self.IST, self.INIT, self.CFG, self.LO, self.HI, self.OBS,
                     self.INFO)

    def step(self, live: np.ndarray, threads: int) -> None:
        """Step the live rows in ``threads`` chunks (the calling thread runs the first; the
        kernel releases the GIL, so on a busy machine the chunks just run one after the
        other)."""
        args = self.args()
        if threads <= 1 or not _concurrent_kernels_ok():
            _run_block(0, self.n, live, args)
            return
        bounds = self._bounds.get(threads)
        if bounds is None:
            bounds = self._bounds[threads] = [int(x) for x in
                                              np.linspace(0, self.n, threads + 1)]
        pool = _thread_pool(threads - 1)
        futs = [pool.submit(_run_block, lo, hi, live, args)
                for lo, hi in itertools.pairwise(bounds[1:])]
        _run_block(0, bounds[1], live, args)
        for f in futs:
            f.result()

    def args(self) -> tuple[Any, ...]:
        return (*self.pool.table, self.RI, self.RF, self.VP, self.U, self.ST, self.IST, self.ACT,
                self.CFG, self.LO, self.HI, self.OBS, self.INFO, self.REW, self.TERM, self.TRUNC)


_POOL: ThreadPoolExecutor | None = None
_NO_ROWS = np.zeros(0, dtype=np.int64)


def _run_block(lo: int, hi: int, live: np.ndarray, args: tuple[Any, ...]) -> None:
    """Rows lo..hi-1 through the parallel-compiled kernel with one numba thread (restored)."""
    prev = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        S.step_block(lo, hi, live, *args)
    finally:
        numba.set_num_threads(prev)


def _concurrent_kernels_ok() -> bool:
    """Numba parallel kernels may run concurrently from several threads unless numba uses
    its workqueue threading layer (not thread-safe); unknown before the first launch."""
    try:
        return numba.threading_layer() != "workqueue"
    except ValueError:  # no parallel kernel has run yet
        return False


def _thread_pool(workers: int) -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None or _POOL._max_workers < workers:
        _POOL = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="fatigue_sim_env")
    return _POOL


def _check_s0(s0: Any) -> float | tuple[float, float]:
    """A start station [m] or a (low, high) range drawn uniformly per episode."""
    if isinstance(s0, list | tuple):
        if len(s0) != 2:
            raise ValueError(f"s0 range must be (low, high), got {s0!r}")
        lo = check_scalar("s0 low", s0[0], 0.0, None, unit="m")
        return lo, check_scalar("s0 high", s0[1], lo, None, unit="m")
    return check_scalar("s0", s0, 0.0, None, unit="m")


class _ScenarioSpec:
    """Constructor-level scenario defaults and their resolution with draws and options."""

    def __init__(self, road: Any, road_seed: int | None, n_road_seeds: int | None,
                 vehicle: Any, speed: Any, s0: float, init_offset: float, init_heading: float,
                 half_width: float, max_speed: float) -> None:
        self.road = road
        self.road_seed = None if road_seed is None else check_int("road_seed", road_seed, 0)
        self.n_road_seeds = None if n_road_seeds is None else check_int(
            "n_road_seeds", n_road_seeds, 1, 2**31)
        self.vehicle = vehicle
        self.speed = speed
        self.s0 = _check_s0(s0)
        self.init_offset = check_scalar("init_offset", init_offset, 0.0, half_width,
                                        hi_open=True, unit="m")
        self.init_heading = check_scalar("init_heading", init_heading, 0.0, 0.5, unit="rad")
        self.half_width = half_width
        self.max_speed = max_speed
        # validate the static parts now (fail at construction, not at the first reset)
        if isinstance(speed, int | float) and not isinstance(speed, bool):
            self.speed = resolve_speed(speed, 0.5, max_speed)
        self.resolve(np.full(N_DRAWS, 0.5), {"y0": 0.0})

    def resolve(self, z: np.ndarray, options: dict[str, Any] | None) -> Scenario:
        if not options:
            return self._resolve_default(z)
        opt = dict(options)
        unknown = set(opt) - set(OPTION_KEYS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid options are "
                             f"{list(OPTION_KEYS)}")
        road_seed = opt.get("road_seed", self.road_seed)
        if road_seed is not None:
            road_seed = check_int("road_seed", road_seed, 0)
        road, used_seed = resolve_road(opt.get("road", self.road), road_seed, z[0], z[1],
                                       self.n_road_seeds)
        vehicle = resolve_vehicle(opt.get("vehicle", self.vehicle), z[2])
        speed = resolve_speed(opt.get("speed", self.speed), z[3], self.max_speed)
        s0 = _check_s0(opt.get("s0", self.s0))
        if isinstance(s0, tuple):
            s0 = s0[0] + z[6] * (s0[1] - s0[0])
        hw = self.half_width
        y0 = opt["y0"] if "y0" in opt else self.init_offset * (2.0 * z[4] - 1.0)
        y0 = check_scalar("y0", y0, -hw, hw, lo_open=True, hi_open=True, unit="m")
        h0 = opt["heading0"] if "heading0" in opt else self.init_heading * (2.0 * z[5] - 1.0)
        h0 = check_scalar("heading0", h0, -math.pi / 2, math.pi / 2, lo_open=True,
                          hi_open=True, unit="rad")
        return Scenario(road=road, vehicle=vehicle, speed=speed, s0=s0, y0=y0, heading0=h0,
                        road_seed=used_seed)

    def _resolve_default(self, z: np.ndarray) -> Scenario:
        """resolve() without options (autoresets): the checks of the static parts were done
        at construction; y0 and heading0 are inside their ranges by construction."""
        road, used_seed = resolve_road(self.road, self.road_seed, z[0], z[1], self.n_road_seeds)
        vehicle = resolve_vehicle(self.vehicle, z[2])
        speed = self.speed
        if speed is not None and not isinstance(speed, int | float | np.ndarray):
            speed = resolve_speed(speed, z[3], self.max_speed)
        s0 = self.s0
        if isinstance(s0, tuple):
            s0 = s0[0] + z[6] * (s0[1] - s0[0])
        return Scenario(road=road, vehicle=vehicle, speed=speed, s0=s0,
                        y0=self.init_offset * (2.0 * z[4] - 1.0),
                        heading0=self.init_heading * (2.0 * z[5] - 1.0), road_seed=used_seed)


def _settings_and_spec(kw: dict[str, Any]) -> tuple[EnvSettings, _ScenarioSpec]:
    preview, reward = kw["preview"] or PreviewGrid(), kw["reward"] or RewardConfig()
    if isinstance(preview, dict):  # JSON-friendly forms (e.g. from a saved model's metadata)
        preview = PreviewGrid(**preview)
    if isinstance(reward, dict):
        reward = RewardConfig(**reward)
    settings = EnvSettings(
        dt=kw["dt"], action_repeat=kw["action_repeat"], duration=kw["duration"],
        dtype=kw["dtype"], half_width=kw["half_width"], max_steering=kw["max_steering"],
        max_speed=kw["max_speed"], max_lateral_accel=kw["max_lateral_accel"],
        max_heading_error=kw["max_heading_error"], preview=preview, reward=reward)
    spec = _ScenarioSpec(kw["road"], kw["road_seed"], kw["n_road_seeds"], kw["vehicle"],
                         kw["speed"], kw["s0"],
                         kw["init_offset"], kw["init_heading"], settings.half_width,
                         settings.max_speed)
    return settings, spec


def _spaces(settings: EnvSettings) -> tuple[spaces.Box, spaces.Box]:
    lo, hi = settings.bounds()
    dt = np.dtype(settings.dtype)
    obs = spaces.Box(lo.astype(dt), hi.astype(dt), dtype=dt)
    act = spaces.Box(-1.0, 1.0, shape=(1,), dtype=dt)
    return obs, act


def _parse_action(action: Any) -> float:
    arr = np.asarray(action, dtype=np.float64)
    if arr.size != 1:
        raise ValueError(f"action must have shape (1,) (a normalised steering-wheel angle), "
                         f"got shape {arr.shape}")
    return float(arr.reshape(-1)[0])


_DEFAULTS: dict[str, Any] = {
    "road": "paper", "road_seed": None, "n_road_seeds": 16, "vehicle": "default",
    "speed": None, "dt": 0.01,
    "action_repeat": 1, "duration": 60.0, "dtype": "float32", "half_width": 3.5,
    "max_steering": 4.0, "max_speed": MAX_SPEED, "max_lateral_accel": 15.0,
    "max_heading_error": math.pi / 2, "preview": None, "reward": None, "s0": 0.0,
    "init_offset": 0.0, "init_heading": 0.0,
}


class LaneFollowingEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""
    ## Description

    Lane following on a road of the Zhao (2015) driver-fatigue study (DESIGN.md). A linear
    2-DOF single-track car drives along a road at an exogenous speed; the agent is the driver
    and sets the steering-wheel angle. The dynamics, the sensed signals and the preview profile
    are exactly those of :func:`fatigue_sim.simulate`, so the paper's preview-follower
    (:class:`fatigue_sim.drivers.PreviewFollowerDriver`) run in this env reproduces
    ``simulate`` to rounding, and any other driver (classic controllers, RL policies) plugs
    into the same loop.

    ## Action Space

    ``Box(-1, 1, (1,), dtype)``: the steering-wheel angle δ_sw divided by ``max_steering``
    (default 4 rad ≈ 229°, > 0 steers left). It is held for ``action_repeat`` physics steps of
    ``dt``. Actions outside [-1, 1] are **clipped** (±inf included); a NaN action raises
    ``ValueError``.

    ## Observation Space

    A flat ``Box`` of ``7 + M + 1`` entries (M = horizon / Δτ, default 60) with finite bounds;
    values are clipped to the bounds (the true values are in ``info``). Sensed at t_k before
    the new steering takes effect, in the non-rotating frame of the road point nearest the car
    (DESIGN.md §3.3); ``env.unwrapped.layout.slices`` names the slices.

    | Num   | Observation                             | Unit  | Min             | Max          |
    |-------|-----------------------------------------|-------|-----------------|--------------|
    | 0     | y: lateral offset (> 0 left)            | m     | -2 half_width   | 2 half_width |
    | 1     | ẏ: lateral velocity in the road frame   | m/s   | -max_speed      | max_speed    |
    | 2     | ÿ: a_y with the previous steering held  | m/s²  | -30             | 30           |
    | 3     | heading error ψ − ψ_r                   | rad   | -π              | π            |
    | 4     | yaw rate r                              | rad/s | -π              | π            |
    | 5     | speed u                                 | m/s   | 0               | max_speed    |
    | 6     | previous steering-wheel angle           | rad   | -max_steering   | max_steering |
    | 7 + j | preview profile P_k(τ_j), τ_j = j·Δτ    | m     | -(u_max τ_j + 1)| u_max τ_j + 1|

    P_k(τ_j) is the lateral coordinate, in that frame, of the centreline point at station
    s_k + u_k·τ_j (default grid Δτ = 0.05 s to 3 s, ``preview=PreviewGrid(...)``).

    ## Rewards

    Per step (:class:`RewardConfig`): ``1 − mean_sub[(y/half_width)²] − 0.01·(δ̇_sw / 1 rad/s)²``
    with y after each physics sub-step and δ̇_sw = (δ_sw,k − δ_sw,k−1)/(dt·action_repeat).
    On the road the offset term lies in [0, 1].

    ## Starting State

    At station ``s0`` (default 0) with lateral offset y0 ~ U(−init_offset, init_offset) and
    heading error ψ0 ~ U(−init_heading, init_heading) (both 0 by default: on the centreline,
    aligned, as DESIGN.md §3.3), v = r = 0, previous steering 0. Every reset draws exactly seven
    uniforms from ``self.np_random`` (road choice, road seed, vehicle choice, speed, y0, ψ0,
    s0), whether or not they are used, so seeded resets reproduce bit for bit.

    ## Episode End

    1. Termination: the centre of mass is more than ``half_width`` (default 3.5 m) from the
       centreline (the car left the road), or the loop diverged as :func:`fatigue_sim.simulate`
       defines it: |a_y| > ``max_lateral_accel`` (15 m/s²), heading error >
       ``max_heading_error`` (π/2), or a non-finite state (``info`` then holds the last finite
       state).
    2. Truncation: ``duration`` (default 60 s) elapsed, or the preview reaches the road's end
       (s + u·horizon ≥ road length).

    ## Arguments

    * ``road`` (``"paper"``): a Road, a preset name, road JSON text or a ``.json`` path, a
      dict, or a list of those (uniform choice per episode).
    * ``road_seed`` (None): seed of a preset road; None draws one per episode from
      ``np_random`` among ``n_road_seeds`` (16; None: 2³¹) seeds.
    * ``vehicle`` (``"default"``): VehicleParams, a variant name or index, ``"random"`` (the 14
      variants of DESIGN.md §3.2) or a list.
    * ``speed`` (None): None is the road's speed profile; a constant [m/s]; ``(low, high)`` a
      uniform constant per episode; a 1-D array of u(t_k) (its last value held).
    * ``dt`` (0.01 s) physics step; ``action_repeat`` (1) physics steps per env step;
      ``duration`` (60 s) time limit.
    * ``dtype`` (``"float32"``): observation and action dtype; ``"float64"`` for exact work.
    * ``half_width`` (3.5 m) road half-width; ``max_steering`` (4 rad) steering-wheel angle of
      action ±1; ``max_speed`` (40 m/s) speed bound of the observation;
      ``max_lateral_accel`` (15 m/s²), ``max_heading_error`` (π/2 rad) divergence limits.
    * ``preview`` (``PreviewGrid()``), ``reward`` (``RewardConfig()``); dicts of their fields
      are accepted too.
    * ``s0`` (0 m) start station, or a ``(low, high)`` range drawn per episode;
      ``init_offset``, ``init_heading`` (0) ranges of the random initial offset [m] and heading
      error [rad].
    * ``render_mode`` (None): ``"rgb_array"`` draws the top view (road, track, car, preview
      points) and live traces of y and δ_sw.

    ``reset(seed=, options=)`` accepts options ``road``, ``road_seed``, ``vehicle``, ``speed``,
    ``s0``, ``y0``, ``heading0`` overriding the defaults for that episode. ``info`` carries the
    true state after each step: ``t, s, u, y, ydot, yddot, heading_error, X, Y, psi, v, r,
    section`` (reset info adds ``road``, ``vehicle``, ``scenario``).

    ```python
    >>> import gymnasium as gym, fatigue_sim
    >>> env = gym.make("fatigue_sim/LaneFollowing-v0", road_seed=0)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, obs.dtype
    ((68,), dtype('float32'))

    ```

    ## Vectorized environment

    ``gym.make_vec("fatigue_sim/LaneFollowing-v0", num_envs=N,
    vectorization_mode="vector_entry_point")`` gives :class:`LaneFollowingVectorEnv`, which
    steps all sub-envs in one numba kernel (next-step autoreset; sub-env i seeded seed + i).

    ## Version History
    * v0: Initial version.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, road: Any = "paper", road_seed: int | None = None,
                 n_road_seeds: int | None = 16, vehicle: Any = "default",
                 speed: Any = None, dt: float = 0.01,
                 action_repeat: int = 1, duration: float = 60.0, dtype: Any = "float32",
                 half_width: float = 3.5, max_steering: float = 4.0,
                 max_speed: float = MAX_SPEED, max_lateral_accel: float = 15.0,
                 max_heading_error: float = math.pi / 2, preview: PreviewGrid | None = None,
                 reward: RewardConfig | None = None, s0: float = 0.0,
                 init_offset: float = 0.0, init_heading: float = 0.0,
                 render_mode: str | None = None) -> None:
        kw = dict(road=road, road_seed=road_seed, n_road_seeds=n_road_seeds, vehicle=vehicle,
                  speed=speed, dt=dt,
                  action_repeat=action_repeat, duration=duration, dtype=dtype,
                  half_width=half_width, max_steering=max_steering, max_speed=max_speed,
                  max_lateral_accel=max_lateral_accel, max_heading_error=max_heading_error,
                  preview=preview, reward=reward, s0=s0, init_offset=init_offset,
                  init_heading=init_heading)
        self.settings, self._spec = _settings_and_spec(kw)
        if render_mode is not None:
            check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.metadata = {**self.metadata,
                         "render_fps": max(1, int(round(1.0 / self.settings.step_period)))}
        self.observation_space, self.action_space = _spaces(self.settings)
        self.layout = self.settings.layout
        self._core = _Core(1, self.settings)
        self._live = np.ones(1, dtype=np.bool_)
        self._args = (0, 1, self._live, *self._core.args())
        self._act = self._core.ACT
        self._obs = self._core.OBS[0]
        self._info = self._core.INFO[0]
        self._rew = self._core.REW
        self._term = self._core.TERM
        self._trunc = self._core.TRUNC
        self._max_steering = self.settings.max_steering
        self._needs_reset = True
        self._history: list[np.ndarray] | None = [] if render_mode else None
        self._renderer: Any = None

    # ---- properties --------------------------------------------------------------------------
    @property
    def scenario(self) -> Scenario:
        sc = self._core.scenarios[0]
        if sc is None:
            raise ValueError("call reset() first")
        return sc

    @property
    def road(self) -> Road:
        return self.scenario.road

    @property
    def vehicle(self) -> VehicleParams:
        return self.scenario.vehicle

    @property
    def dt(self) -> float:
        return self.settings.dt

    def state_info(self) -> dict[str, float]:
        """The true state after the last step or reset."""
        info = dict(zip(INFO_KEYS, self._info.tolist()))
        info["section"] = int(info["section"])
        return info

    # ---- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        z = self.np_random.random(N_DRAWS)
        sc = self._spec.resolve(z, options)
        self._core.set_scenario(0, sc)
        self._args = (0, 1, self._live, *self._core.args())  # the road table may have changed
        self._core.reset_rows(np.zeros(1, dtype=np.int64))
        self._needs_reset = False
        info = self.state_info()
        info.update(road=sc.road, vehicle=sc.vehicle, scenario=sc)
        if self._history is not None:
            self._history = [np.append(self._info, 0.0)]
        return self._obs.copy(), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended "
                               "(terminated or truncated): call reset()")
        if type(action) is np.ndarray and action.shape == (1,):
            a = float(action[0])
        else:
            a = _parse_action(action)
        if a != a:
            raise ValueError("action is NaN: the steering action must be a number in [-1, 1] "
                             "(out-of-range values are clipped)")
        if a > 1.0:
            a = 1.0
        elif a < -1.0:
            a = -1.0
        self._act[0] = a * self._max_steering
        S.step_range(*self._args)
        term = bool(self._term[0])
        trunc = bool(self._trunc[0])
        if term or trunc:
            self._needs_reset = True
        info = dict(zip(INFO_KEYS, self._info.tolist()))
        info["section"] = int(info["section"])
        if self._history is not None:
            self._history.append(np.append(self._info, self._act[0]))
        return self._obs.copy(), float(self._rew[0]), term, trunc, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode: create the env with "
                            "render_mode='rgb_array'")
            return None
        if self._core.scenarios[0] is None:
            raise ValueError("call reset() before render()")
        from .render import Renderer

        if self._renderer is None:
            self._renderer = Renderer()
        hist = np.array(self._history)
        return self._renderer.frame(self.road, hist, self.settings)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class LaneFollowingVectorEnv(VectorEnv):
    """Native vector version of :class:`LaneFollowingEnv`: state as arrays over sub-envs, all
    sub-envs stepped by one numba kernel (parallel over sub-envs).

    Parameters
    ----------
    num_envs : int
        Number of sub-environments.
    per_env : sequence of dict, optional
        Per-sub-env overrides of the scenario arguments (``road``, ``road_seed``, ``vehicle``,
        ``speed``, ``s0``, ``init_offset``, ``init_heading``), one dict per sub-env: each
        sub-env may have its own road, vehicle and speed.
    parallel : bool or int, optional
        Step the sub-envs in chunks on that many threads (True: ``numba.get_num_threads()``)
        or serially (False or 1). None (default) uses threads from ``PARALLEL_MIN_ENVS`` (256)
        sub-envs on; below that, handing work to threads costs more than it saves. The kernel
        releases the GIL and the chunks are independent, so results do not depend on this.
    **kwargs
        As :class:`LaneFollowingEnv` (shared by all sub-envs).

    Notes
    -----
    Autoreset is ``AutoresetMode.NEXT_STEP`` (as ``CartPoleVectorEnv``): after a sub-env
    returns terminated or truncated, the next ``step`` ignores its action, resets it (from its
    own generator) and returns the first observation with reward 0 and both flags False. The
    env handles its own time limit. ``reset(seed=s)`` seeds sub-env i with ``s + i`` (a list
    gives one seed per sub-env), each with its own generator, so sub-env i equals
    ``LaneFollowingEnv`` reset with seed ``s + i`` and the same options, step for step.
    ``reset(options=...)`` takes the single-env options, plus ``per_env`` (a list of option
    dicts) and ``reset_mask`` (reset only those sub-envs). ``info`` holds arrays of the true
    state (with ``_key`` masks, Gymnasium's vector-info convention).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 100,
                                          "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, per_env: Sequence[dict[str, Any]] | None = None,
                 parallel: bool | int | None = None, render_mode: str | None = None,
                 **kwargs: Any) -> None:
        self.num_envs = check_int("num_envs", num_envs, 1, 1_000_000)
        unknown = set(kwargs) - set(_DEFAULTS)
        if unknown:
            raise TypeError(f"unexpected keyword argument(s) {sorted(unknown)}")
        kw = {**_DEFAULTS, **kwargs}
        self.settings, base = _settings_and_spec(kw)
        scen_keys = ("road", "road_seed", "n_road_seeds", "vehicle", "speed", "s0",
                     "init_offset", "init_heading")
        if per_env is not None:
            if len(per_env) != self.num_envs:
                raise ValueError(f"per_env must have one dict per sub-env ({self.num_envs}), "
                                 f"got {len(per_env)}")
            self._specs = []
            for i, d in enumerate(per_env):
                bad = set(d) - set(scen_keys)
                if bad:
                    raise ValueError(f"per_env[{i}] has unknown key(s) {sorted(bad)}; valid: "
                                     f"{list(scen_keys)}")
                kwi = {**kw, **d}
                self._specs.append(_settings_and_spec(kwi)[1])
        else:
            self._specs = [base] * self.num_envs
        if render_mode is not None:
            check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.metadata = {**self.metadata,
                         "render_fps": max(1, int(round(1.0 / self.settings.step_period)))}
        self.single_observation_space, self.single_action_space = _spaces(self.settings)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.layout = self.settings.layout
        if parallel is None:
            parallel = self.num_envs >= PARALLEL_MIN_ENVS
        if isinstance(parallel, bool):
            threads = numba.get_num_threads() if parallel else 1
        else:
            threads = check_int("parallel", parallel, 1, 256)
        self.threads = max(1, min(threads, self.num_envs))
        self._core = _Core(self.num_envs, self.settings)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._prev_done = np.zeros(self.num_envs, dtype=np.bool_)
        self._all = np.ones(self.num_envs, dtype=np.bool_)
        self._reset_done = False
        self._history: list[list[np.ndarray]] | None = (
            [[] for _ in range(self.num_envs)] if render_mode else None)
        self._renderer: Any = None

    @property
    def scenarios(self) -> tuple[Scenario | None, ...]:
        return tuple(self._core.scenarios)

    @property
    def roads(self) -> tuple[Road, ...]:
        return tuple(s.road for s in self._core.scenarios if s is not None)

    @property
    def vehicles(self) -> tuple[VehicleParams, ...]:
        return tuple(s.vehicle for s in self._core.scenarios if s is not None)

    def _info_dict(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        block = self._core.INFO.T.copy()
        info: dict[str, Any] = dict(zip(INFO_KEYS, block))
        info["section"] = block[-1].astype(np.int8)
        for key in INFO_KEYS:
            info["_" + key] = self._all
        if extra:
            for key, val in extra.items():
                info[key] = val
                info["_" + key] = self._all
        return info

    def _reset_one(self, b: int, options: dict[str, Any] | None) -> None:
        z = self._rngs[b].random(N_DRAWS)
        self._core.set_scenario(b, self._specs[b].resolve(z, options))

    def reset(self, *, seed: int | Sequence[int] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        n = self.num_envs
        if isinstance(seed, Sequence | np.ndarray) and not isinstance(seed, str):
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must have one entry per sub-env ({n}), got {len(seeds)}")
            super().reset(seed=None)
        else:
            super().reset(seed=seed)
            seeds = [None] * n if seed is None else [check_int("seed", seed, 0) + i
                                                     for i in range(n)]
        opts = dict(options or {})
        mask = opts.pop("reset_mask", None)
        per = opts.pop("per_env", None)
        if per is not None and len(per) != n:
            raise ValueError(f"options['per_env'] must have one dict per sub-env ({n})")
        if mask is None:
            rows = np.arange(n)
        else:
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (n,):
                raise ValueError(f"options['reset_mask'] must have shape ({n},)")
            if not self._reset_done and not mask.all():
                raise ValueError("the first reset must reset every sub-env")
            rows = np.flatnonzero(mask)
        for b in rows:
            if seeds[b] is not None:
                self._rngs[b] = gym_seeding.np_random(int(seeds[b]))[0]
            elif self._rngs[b] is None:
                self._rngs[b] = gym_seeding.np_random()[0]
            o = {**opts, **(per[b] if per is not None else {})}
            self._reset_one(int(b), o)
        self._core.reset_rows(rows)
        self._prev_done[rows] = False
        self._reset_done = True
        if self._history is not None:
            for b in rows:
                self._history[b] = [np.append(self._core.INFO[b], 0.0)]
        roads = np.empty(n, dtype=object)
        vehicles = np.empty(n, dtype=object)
        for b, sc in enumerate(self._core.scenarios):
            roads[b], vehicles[b] = sc.road, sc.vehicle
        return self._core.OBS.copy(), self._info_dict({"road": roads, "vehicle": vehicles})

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        if not self._reset_done:
            raise RuntimeError("step() called before reset()")
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape not in ((n, 1), (n,)):
            raise ValueError(f"actions must have shape ({n}, 1), got {a.shape}")
        a = a.reshape(n)
        done = self._prev_done
        live = ~done
        any_done = bool(done.any())
        nan = np.isnan(a)
        if nan.any():
            bad = np.flatnonzero(nan & live)
            if bad.size:
                raise ValueError(f"action is NaN for sub-env(s) {bad[:10].tolist()}: actions "
                                 f"must be numbers in [-1, 1] (out-of-range values are clipped)")
            a = np.where(live, a, 0.0)  # actions of resetting sub-envs are ignored
        core = self._core
        act = core.ACT
        np.clip(a, -1.0, 1.0, out=act)
        act *= self.settings.max_steering
        reset_rows = np.flatnonzero(done) if any_done else _NO_ROWS
        if reset_rows.size:
            for b in reset_rows:
                self._reset_one(int(b), None)
            core.reset_rows(reset_rows)
        core.step(live, self.threads)
        if reset_rows.size:
            core.REW[reset_rows] = 0.0
            core.TERM[reset_rows] = False
            core.TRUNC[reset_rows] = False
        self._prev_done = core.TERM | core.TRUNC
        if self._history is not None:
            for b in range(n):
                row = np.append(core.INFO[b], core.ACT[b])
                if done[b]:
                    self._history[b] = [row]
                else:
                    self._history[b].append(row)
        return (core.OBS.copy(), core.REW.copy(), core.TERM.copy(), core.TRUNC.copy(),
                self._info_dict())

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode: create the env with "
                            "render_mode='rgb_array'")
            return None
        if not self._reset_done:
            raise ValueError("call reset() before render()")
        from .render import Renderer

        if self._renderer is None:
            self._renderer = Renderer()
        return tuple(self._renderer.frame(sc.road, np.array(h), self.settings)
                     for sc, h in zip(self._core.scenarios, self._history))

    def close_extras(self, **kwargs: Any) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


__all__ = ["ENV_ID", "INFO_KEYS", "OPTION_KEYS", "EnvSettings", "LaneFollowingEnv",
           "LaneFollowingVectorEnv", "RewardConfig", "Scenario"]
