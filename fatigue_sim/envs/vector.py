"""The native vector version of ``fatigue_sim/LaneFollowing-v0``.

All sub-envs live in one :class:`~fatigue_sim.envs.core.EnvCore` and are stepped by one numba
kernel; sub-env i equals :class:`~fatigue_sim.envs.LaneFollowingEnv` reset with seed + i, step
for step (``tests/test_env_vector.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numba
import numpy as np
from gymnasium.utils import seeding as gym_seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._validate import check_choice, check_int
from ..complex_vehicle import ComplexVehicle
from ..road import Road
from ..vehicle import VehicleParams
from . import _step as S
from ._step_complex import XINFO_KEYS
from .actions import real_action
from .core import EnvCore
from .scenario import N_DRAWS, SCENARIO_KEYS, Scenario, env_defaults, settings_and_spec

INFO_KEYS = S.INFO_KEYS
PARALLEL_MIN_ENVS = 256
_NO_ROWS = np.zeros(0, dtype=np.int64)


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
        sub-env may have its own road, vehicle (a linear or a complex car: rows of either
        plant are stepped by their own kernel) and speed.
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
    state (with ``_key`` masks, Gymnasium's vector-info convention); when a sub-env drives a
    ComplexVehicle it adds ``delta_rw``, ``roll`` and ``u_ref``, masked to those sub-envs.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 100,
                                          "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, per_env: Sequence[dict[str, Any]] | None = None,
                 parallel: bool | int | None = None, render_mode: str | None = None,
                 **kwargs: Any) -> None:
        self.num_envs = check_int("num_envs", num_envs, 1, 1_000_000)
        defaults = env_defaults()
        unknown = set(kwargs) - set(defaults)
        if unknown:
            raise TypeError(f"unexpected keyword argument(s) {sorted(unknown)}")
        kw = {**defaults, **kwargs}
        self.settings, base = settings_and_spec(kw)
        scen_keys = SCENARIO_KEYS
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
                self._specs.append(settings_and_spec(kwi)[1])
        else:
            self._specs = [base] * self.num_envs
        if render_mode is not None:
            check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.metadata = {**self.metadata,
                         "render_fps": max(1, int(round(1.0 / self.settings.step_period)))}
        self.single_observation_space, self.single_action_space = self.settings.spaces()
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
        self._core = EnvCore(self.num_envs, self.settings)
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
    def vehicles(self) -> tuple[VehicleParams | ComplexVehicle, ...]:
        return tuple(s.vehicle for s in self._core.scenarios if s is not None)

    def _fresh_outputs(self, keep: bool) -> None:
        """Give the core new OBS and INFO arrays before the kernels write them: the arrays
        returned by the last step or reset are the caller's and are never written again, so
        they are handed out without a copy. ``keep``: start from the current values (a partial
        reset leaves the other rows as they are); else every row is written by the kernels
        (each row is either reset or stepped)."""
        core = self._core
        if keep:
            core.OBS = core.OBS.copy()
            core.INFO = core.INFO.copy()
        else:
            core.OBS = np.empty_like(core.OBS)
            core.INFO = np.empty_like(core.INFO)

    def _info_dict(self, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        block = self._core.INFO  # (N_INFO, n), not written again (_fresh_outputs)
        info: dict[str, Any] = dict(zip(INFO_KEYS, block))
        info["section"] = block[-1].astype(np.int8)
        for key in INFO_KEYS:
            info["_" + key] = self._all
        cx = self._core.CX
        if cx is not None and cx.any():  # complex extras, present for the complex sub-envs
            xblock = self._core.XINFO.T.copy()
            mask = cx.copy()
            for key, col in zip(XINFO_KEYS, xblock):
                info[key] = col
                info["_" + key] = mask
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
        self._fresh_outputs(keep=True)
        self._core.reset_rows(rows)
        self._prev_done[rows] = False
        self._reset_done = True
        if self._history is not None:
            for b in rows:
                self._history[b] = [np.append(self._core.INFO[:, b], 0.0)]
        roads = np.empty(n, dtype=object)
        vehicles = np.empty(n, dtype=object)
        for b, sc in enumerate(self._core.scenarios):
            roads[b], vehicles[b] = sc.road, sc.vehicle
        return self._core.OBS, self._info_dict({"road": roads, "vehicle": vehicles})

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        if not self._reset_done:
            raise RuntimeError("step() called before reset()")
        n = self.num_envs
        a = real_action(actions, self.action_space)  # real-valued only (issue 9)
        if a.shape not in ((n, 1), (n,)):
            raise ValueError(f"actions must have shape ({n}, 1) in the action space "
                             f"{self.action_space}, got {a.shape}")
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
        for b in reset_rows:
            self._reset_one(int(b), None)
        self._fresh_outputs(keep=False)  # every row is reset or stepped below
        if reset_rows.size:
            core.reset_rows(reset_rows)
        core.step(live, self.threads)
        if reset_rows.size:
            core.REW[reset_rows] = 0.0
            core.TERM[reset_rows] = False
            core.TRUNC[reset_rows] = False
        self._prev_done = core.TERM | core.TRUNC
        if self._history is not None:
            for b in range(n):
                row = np.append(core.INFO[:, b], core.ACT[b])
                if done[b]:
                    self._history[b] = [row]
                else:
                    self._history[b].append(row)
        return (core.OBS, core.REW.copy(), core.TERM.copy(), core.TRUNC.copy(),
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


__all__ = ["PARALLEL_MIN_ENVS", "LaneFollowingVectorEnv"]
