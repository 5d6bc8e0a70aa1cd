"""The driver protocol: how a driver reads a lane-following observation and returns an action.

Any object with ``reset(seed=None)``, ``act(obs) -> action`` and ``act_batch(obs) -> actions``
drives :class:`fatigue_sim.envs.LaneFollowingEnv`, its native vector env and the highway-env
adapter. The observation layout those environments share is :class:`ObservationLayout`::

    index   name            unit     meaning (DESIGN.md §3.3, sensed at t_k)
    0       y               m        lateral offset of the centre of mass, > 0 left
    1       ydot            m/s      lateral velocity in the road frame at s_k
    2       yddot           m/s²     lateral acceleration a_y with the previous steering held
    3       heading_error   rad      ψ − ψ_r(s_k), wrapped to (−π, π]
    4       yaw_rate        rad/s    r
    5       speed           m/s      u_k
    6       prev_steering   rad      steering-wheel angle applied on the previous step
    7 + j   preview[j]      m        P_k(τ_j), τ_j = j·Δτ, j = 0..M (the preview profile)

The action is the steering-wheel angle divided by ``max_steering`` (``Box(-1, 1, (1,))``).

Drivers derived from :class:`BaseDriver` are bound to a layout (``driver.bind(env)``) and keep
one row of internal state per environment, so ``act_batch`` drives a vector env directly; row i
with ``reset(seed=s)`` uses the seed ``s + i``, as vector envs do (DESIGN.md §2, "Seeds").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._validate import check_int, check_scalar
from ..preview import PreviewGrid

OBS_Y, OBS_YDOT, OBS_YDDOT, OBS_HEADING, OBS_YAW_RATE, OBS_SPEED, OBS_PREV_STEERING = range(7)
OBS_PREVIEW = 7
"""Index of P_k(τ_0) in the observation; the preview occupies the last M + 1 entries."""
SCALAR_NAMES: tuple[str, ...] = ("y", "ydot", "yddot", "heading_error", "yaw_rate", "speed",
                                 "prev_steering")
SCALAR_UNITS: tuple[str, ...] = ("m", "m/s", "m/s^2", "rad", "rad/s", "m/s", "rad")
DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class ObservationLayout:
    """Layout of a lane-following observation and the scaling of the action.

    Parameters
    ----------
    dt : float
        Physics step [s].
    action_repeat : int
        Physics steps per environment step (the action is held over them).
    preview : PreviewGrid
        Grid of the preview profile in the observation.
    max_steering : float
        Steering-wheel angle [rad] of action ±1.
    dtype : {"float32", "float64"}
        Observation and action dtype.
    """

    dt: float
    action_repeat: int = 1
    preview: PreviewGrid = field(default_factory=PreviewGrid)
    max_steering: float = 4.0
    dtype: str = "float32"

    def __post_init__(self) -> None:
        check_scalar("ObservationLayout.dt", self.dt, 0.0, 1.0, lo_open=True, unit="s")
        check_int("ObservationLayout.action_repeat", self.action_repeat, 1, 10_000)
        if not isinstance(self.preview, PreviewGrid):
            raise ValueError("ObservationLayout.preview must be a PreviewGrid")
        check_scalar("ObservationLayout.max_steering", self.max_steering, 0.0, 20.0,
                     lo_open=True, unit="rad")
        if str(np.dtype(self.dtype)) not in DTYPES:
            raise ValueError(f"ObservationLayout.dtype must be one of {DTYPES}, got {self.dtype!r}")
        object.__setattr__(self, "dtype", str(np.dtype(self.dtype)))

    @property
    def step_period(self) -> float:
        """Time between two decisions [s]: dt · action_repeat."""
        return self.dt * self.action_repeat

    @property
    def obs_dim(self) -> int:
        return OBS_PREVIEW + self.preview.M + 1

    @property
    def slices(self) -> dict[str, slice]:
        """Named slices of the observation vector."""
        out = {name: slice(i, i + 1) for i, name in enumerate(SCALAR_NAMES)}
        out["preview"] = slice(OBS_PREVIEW, self.obs_dim)
        return out

    @property
    def names(self) -> tuple[str, ...]:
        """One name per observation entry (``preview[j]`` for P_k(j·Δτ))."""
        return SCALAR_NAMES + tuple(f"preview[{j}]" for j in range(self.preview.M + 1))

    @property
    def units(self) -> tuple[str, ...]:
        return SCALAR_UNITS + ("m",) * (self.preview.M + 1)

    def unpack(self, obs: Any) -> dict[str, np.ndarray]:
        """Named views of an observation (or a batch of them, leading axis)."""
        obs = np.asarray(obs)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs must have {self.obs_dim} entries on its last axis, "
                             f"got shape {obs.shape}")
        out = {name: obs[..., i] for i, name in enumerate(SCALAR_NAMES)}
        out["preview"] = obs[..., OBS_PREVIEW:]
        return out

    def to_action(self, delta_sw: Any) -> np.ndarray:
        """Action(s) for steering-wheel angle(s) [rad]: δ_sw / max_steering clipped to [−1, 1]."""
        a = np.clip(np.asarray(delta_sw, dtype=np.float64) / self.max_steering, -1.0, 1.0)
        return a.astype(self.dtype)


def layout_of(target: Any) -> ObservationLayout:
    """The :class:`ObservationLayout` of an environment (wrapped or not) or a layout itself."""
    if isinstance(target, ObservationLayout):
        return target
    for obj in (target, getattr(target, "unwrapped", None)):
        lay = getattr(obj, "layout", None)
        if isinstance(lay, ObservationLayout):
            return lay
    raise ValueError(f"cannot find an ObservationLayout on {type(target).__name__}: pass a "
                     f"fatigue_sim lane-following environment or an ObservationLayout")


@runtime_checkable
class Driver(Protocol):
    """What a driver must provide to run in the lane-following environments."""

    def reset(self, seed: Any = None) -> None:
        """Start a new episode (seed: the driver's own random stream)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action of shape (1,) for one observation."""

    def act_batch(self, obs: np.ndarray) -> np.ndarray:
        """Actions of shape (n, 1) for observations of shape (n, obs_dim)."""


class _Runtime:
    """Per-row state of a bound driver (created lazily; the subclasses own ``rows``)."""

    def __init__(self) -> None:
        self.layout: ObservationLayout | None = None
        self.vehicle: Any = None
        self.seed: Any = None
        self.n: int = 0
        self.rows: dict[str, Any] = {}
        self.last_delta_cmd = np.zeros(0)
        self.last_noise = np.zeros(0)


def _row_seeds(seed: Any, n: int) -> list[Any]:
    """Seed of row i: ``seed + i`` for an int, the entries of a sequence, or None."""
    if seed is None:
        return [None] * n
    if isinstance(seed, Sequence | np.ndarray) and not isinstance(seed, str | bytes):
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed must have one entry per row ({n}), got {len(seeds)}")
        for s in seeds:
            if s is not None:
                check_int("seed", s, 0)
        return seeds
    base = check_int("seed", seed, 0)
    return [base + i for i in range(n)]


class BaseDriver:
    """Base class of the fatigue_sim drivers: binding, batching and seeding.

    Subclasses implement ``_init_rows(n, seeds)`` (state for n rows),
    ``_reset_rows(idx, seeds)`` (restart some rows) and ``_steer(obs) -> delta_sw`` (steering-
    wheel angle [rad] per row from finite observations of shape (n, obs_dim), float64 unless
    the subclass's ``_checked_obs`` passes float32 through). They may set
    ``self._rt.last_delta_cmd`` / ``last_noise`` (the steering before the disturbance and the
    disturbance itself) for :func:`fatigue_sim.rollout` records.
    """

    @property
    def _rt(self) -> _Runtime:
        rt = self.__dict__.get("_driver_runtime")
        if rt is None:
            rt = _Runtime()
            self.__dict__["_driver_runtime"] = rt
        return rt

    # ---- binding ------------------------------------------------------------------------------
    def bind(self, target: Any, *, vehicle: Any = None) -> BaseDriver:
        """Attach the driver to an environment's observation layout; returns ``self``.

        Parameters
        ----------
        target : env or ObservationLayout
            A lane-following environment (wrapped or not), its vector env, the highway-env
            adapter, or a layout.
        vehicle : VehicleParams or sequence of them, optional
            The true car (one per row for a vector env), used only by drivers that have no
            vehicle model of their own (as :func:`fatigue_sim.simulate` does for a bare
            preview-follower).
        """
        rt = self._rt
        new = layout_of(target)
        if rt.layout is not None and new != rt.layout:
            rt.n = 0  # a different layout invalidates the row state
        rt.layout = new
        rt.vehicle = vehicle
        self._on_bind()
        return self

    def _on_bind(self) -> None:
        """Hook: the layout or the true-vehicle hint changed."""
        self._rt.n = 0

    def vehicle_hint(self, row: int) -> Any:
        """The true car given to :meth:`bind` for ``row`` (None if none was given)."""
        v = self._rt.vehicle
        if isinstance(v, list | tuple):
            if len(v) != self._rt.n and self._rt.n:
                raise ValueError(f"bind(vehicle=...) gave {len(v)} cars for {self._rt.n} rows")
            return v[row] if row < len(v) else None
        return v

    @property
    def layout(self) -> ObservationLayout:
        lay = self._rt.layout
        if lay is None:
            raise ValueError(f"{type(self).__name__} is not bound to an environment: call "
                             f"driver.bind(env) first (fatigue_sim.rollout does it for you)")
        return lay

    @property
    def num_rows(self) -> int:
        """Number of environments whose state the driver holds (0 before the first action)."""
        return self._rt.n

    # ---- episodes -----------------------------------------------------------------------------
    def reset(self, seed: Any = None, *, num_envs: int | None = None) -> None:
        """Start new episodes.

        Parameters
        ----------
        seed : int, sequence of int, or None
            The driver's own random stream. An int ``s`` gives row i the seed ``s + i``; a
            sequence gives one seed per row; None draws fresh entropy.
        num_envs : int, optional
            Number of rows; by default one per seed in a sequence, else fixed by the first
            observation batch.
        """
        rt = self._rt
        if isinstance(seed, Sequence | np.ndarray) and not isinstance(seed, str | bytes):
            n = len(seed)
            if num_envs is not None and num_envs != n:
                raise ValueError(f"num_envs ({num_envs}) must match the number of seeds ({n})")
            num_envs = n
        elif seed is not None:
            check_int("seed", seed, 0)
        rt.seed = seed
        rt.n = 0
        if num_envs is not None:
            self._ensure_rows(check_int("num_envs", num_envs, 1))

    def reset_rows(self, rows: Any, seeds: Any = None) -> None:
        """Restart the episodes of some rows (vector-env autoreset); their generators continue
        unless ``seeds`` (one per selected row) are given."""
        idx = np.flatnonzero(np.asarray(rows)) if np.asarray(rows).dtype == bool else \
            np.asarray(rows, dtype=np.int64).ravel()
        if idx.size == 0 or self._rt.n == 0:
            return
        if np.any((idx < 0) | (idx >= self._rt.n)):
            raise ValueError(f"rows must be in [0, {self._rt.n - 1}]")
        row_seeds = None if seeds is None else _row_seeds(seeds, idx.size)
        self._reset_rows(idx, row_seeds)

    def _ensure_rows(self, n: int) -> None:
        rt = self._rt
        if rt.n == n:
            return
        if rt.n != 0:
            raise ValueError(f"{type(self).__name__} holds state for {rt.n} environment(s) but "
                             f"got {n} observation(s): call reset(num_envs={n}) first")
        self.layout  # noqa: B018  (raises a clear error if unbound)
        self._init_rows(n, _row_seeds(rt.seed, n))
        rt.n = n
        rt.last_delta_cmd = np.zeros(n)
        rt.last_noise = np.zeros(n)

    # ---- acting -------------------------------------------------------------------------------
    def act(self, obs: Any) -> np.ndarray:
        """Action of shape (1,) in [−1, 1] for one observation."""
        return self.act_batch(np.asarray(obs)[None, :])[0]

    def act_batch(self, obs: Any) -> np.ndarray:
        """Actions of shape (n, 1) in [−1, 1] for observations of shape (n, obs_dim)."""
        lay = self.layout
        o = np.asarray(obs)
        if o.ndim != 2 or o.shape[1] != lay.obs_dim:
            raise ValueError(f"obs must have shape (n, {lay.obs_dim}), got {o.shape}")
        o = self._checked_obs(o)
        self._ensure_rows(o.shape[0])
        dsw = self._steer(o)
        self._rt.last_steering = dsw
        return lay.to_action(dsw)[:, None]

    def _checked_obs(self, obs: np.ndarray) -> np.ndarray:
        """The (n, obs_dim) batch as ``_steer`` takes it: a C-contiguous float64 copy, or
        ValueError if an entry is NaN or infinite (before any row state changes)."""
        o = np.ascontiguousarray(obs, dtype=np.float64)
        if not np.all(np.isfinite(o)):
            raise ValueError("obs must be finite")
        return o

    @property
    def last_delta_cmd(self) -> np.ndarray:
        """Steering before the disturbance on the last step, per row [rad]."""
        return self._rt.last_delta_cmd

    @property
    def last_noise(self) -> np.ndarray:
        """Disturbance added on the last step, per row [rad]."""
        return self._rt.last_noise

    # ---- to implement -------------------------------------------------------------------------
    def _init_rows(self, n: int, seeds: list[Any]) -> None:
        raise NotImplementedError

    def _reset_rows(self, idx: np.ndarray, seeds: list[Any] | None) -> None:
        raise NotImplementedError

    def _steer(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError


__all__ = ["DTYPES", "OBS_HEADING", "OBS_PREVIEW", "OBS_PREV_STEERING", "OBS_SPEED", "OBS_Y",
           "OBS_YAW_RATE", "OBS_YDDOT", "OBS_YDOT", "SCALAR_NAMES", "SCALAR_UNITS", "BaseDriver",
           "Driver", "ObservationLayout", "layout_of"]
