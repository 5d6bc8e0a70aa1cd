"""``fatigue_sim/LaneFollowing-v0``: the agent drives the paper's driver–vehicle–road loop.

The agent is the driver: it sees what the paper's preview-follower senses (DESIGN.md §3.3) and
sets the steering-wheel angle. Dynamics, sensing and the preview profile are those of
:func:`fatigue_sim.simulate` — the step kernels call :mod:`fatigue_sim._kernels` — so the
preview-follower rolled out in this env reproduces ``simulate`` (``tests/test_rollout.py``).
The env is the one-row case of :class:`~fatigue_sim.envs.core.EnvCore`; its native vector
version is :class:`~fatigue_sim.envs.vector.LaneFollowingVectorEnv`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from .._validate import check_choice
from ..complex_vehicle import ComplexVehicle
from ..preview import PreviewGrid
from ..road import Road
from ..vehicle import VehicleParams
from . import _step as S
from ._step_complex import XINFO_KEYS
from .actions import real_action
from .core import EnvCore
from .scenario import N_DRAWS, Scenario, ScenarioSettings, settings_and_spec
from .settings import EnvSettings, RewardConfig
from .vector import LaneFollowingVectorEnv

ENV_ID = "fatigue_sim/LaneFollowing-v0"
INFO_KEYS = S.INFO_KEYS
_SC = ScenarioSettings
_ES = EnvSettings


def _parse_action(action: Any, space: Any = "Box(-1.0, 1.0, (1,))") -> float:
    arr = real_action(action, space)  # real numbers and real arrays only (issue 9)
    if arr.size != 1:
        raise ValueError(f"action must have shape (1,) (a normalised steering-wheel angle) in "
                         f"the action space {space}, got shape {arr.shape}")
    return float(arr.reshape(-1)[0])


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

    The plant may instead be a :class:`~fatigue_sim.complex_vehicle.ComplexVehicle` (the
    CommonRoad MB or STD car behind its steering servo and speed controller): its rows step
    the loop of :func:`fatigue_sim.simulate_complex.simulate_complex` (the paper's driver
    reproduces it bit for bit, ``tests/test_env_complex.py``). The speed is then the
    *reference* its speed
    controller follows and must lie in the car's validity range (3 m/s to 40 m/s or the
    parameter set's v_max); the observed speed ``u`` and the preview use the car's actual
    forward speed, ``ÿ`` is the complex car's a_y, and ``info`` adds ``delta_rw`` (front
    road-wheel angle [rad]), ``roll`` [rad] and ``u_ref`` [m/s]. The episode also terminates when
    the car's speed falls below 1.5 m/s. A driver that needs a car model is given the car's
    equivalent 2-DOF car (:func:`fatigue_sim.equivalent.equivalent_2dof`; ``rollout`` does).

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
    * ``vehicle`` (``"default"``): VehicleParams, a ComplexVehicle, a variant name or index,
      ``"random"`` (the 14 variants of DESIGN.md §3.2), a car's ``to_dict()`` or a list.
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

    # defaults: ScenarioSettings (_SC) and EnvSettings (_ES), where they are defined
    def __init__(self, road: Any = _SC.road, road_seed: int | None = _SC.road_seed,
                 n_road_seeds: int | None = _SC.n_road_seeds, vehicle: Any = _SC.vehicle,
                 speed: Any = _SC.speed, dt: float = _ES.dt,
                 action_repeat: int = _ES.action_repeat, duration: float = _ES.duration,
                 dtype: Any = _ES.dtype, half_width: float = _ES.half_width,
                 max_steering: float = _ES.max_steering, max_speed: float = _ES.max_speed,
                 max_lateral_accel: float = _ES.max_lateral_accel,
                 max_heading_error: float = _ES.max_heading_error,
                 preview: PreviewGrid | None = None, reward: RewardConfig | None = None,
                 s0: float = _SC.s0, init_offset: float = _SC.init_offset,
                 init_heading: float = _SC.init_heading,
                 render_mode: str | None = None) -> None:
        kw = dict(road=road, road_seed=road_seed, n_road_seeds=n_road_seeds, vehicle=vehicle,
                  speed=speed, dt=dt,
                  action_repeat=action_repeat, duration=duration, dtype=dtype,
                  half_width=half_width, max_steering=max_steering, max_speed=max_speed,
                  max_lateral_accel=max_lateral_accel, max_heading_error=max_heading_error,
                  preview=preview, reward=reward, s0=s0, init_offset=init_offset,
                  init_heading=init_heading)
        self.settings, self._spec = settings_and_spec(kw)
        if render_mode is not None:
            check_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.metadata = {**self.metadata,
                         "render_fps": max(1, int(round(1.0 / self.settings.step_period)))}
        self.observation_space, self.action_space = self.settings.spaces()
        self.layout = self.settings.layout
        self._core = EnvCore(1, self.settings)
        self._live = np.ones(1, dtype=np.bool_)
        self._kernel = S.step_range
        self._args = (0, 1, self._live, *self._core.args())
        self._complex = False
        self._act = self._core.ACT
        self._obs = self._core.OBS[0]
        self._info = self._core.INFO[:, 0]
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
    def vehicle(self) -> VehicleParams | ComplexVehicle:
        return self.scenario.vehicle

    @property
    def dt(self) -> float:
        return self.settings.dt

    def state_info(self) -> dict[str, float]:
        """The true state after the last step or reset."""
        info = dict(zip(INFO_KEYS, self._info.tolist()))
        info["section"] = int(info["section"])
        if self._complex:
            info.update(zip(XINFO_KEYS, self._core.XINFO[0].tolist()))
        return info

    # ---- Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        z = self.np_random.random(N_DRAWS)
        sc = self._spec.resolve(z, options)
        self._core.set_scenario(0, sc)
        # the road table may have changed; a ComplexVehicle has its own kernel
        kernel, args = self._core.kernel_and_args(0)
        self._kernel = kernel
        self._args = (0, 1, self._live, *args)
        self._complex = self._core.is_complex(0)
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
        if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
            a = float(action[0])
        else:
            a = _parse_action(action, self.action_space)
        if a != a:
            raise ValueError("action is NaN: the steering action must be a number in [-1, 1] "
                             "(out-of-range values are clipped)")
        if a > 1.0:
            a = 1.0
        elif a < -1.0:
            a = -1.0
        self._act[0] = a * self._max_steering
        self._kernel(*self._args)
        term = bool(self._term[0])
        trunc = bool(self._trunc[0])
        if term or trunc:
            self._needs_reset = True
        info = dict(zip(INFO_KEYS, self._info.tolist()))
        info["section"] = int(info["section"])
        if self._complex:
            info.update(zip(XINFO_KEYS, self._core.XINFO[0].tolist()))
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


__all__ = ["ENV_ID", "INFO_KEYS", "LaneFollowingEnv", "LaneFollowingVectorEnv"]
