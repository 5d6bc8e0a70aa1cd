"""The vector env's fast paths give the reference numbers bit for bit.

* ``_kernels.preview_row`` (eight points at a time in ``preview_oct``'s vector lanes on AVX-512
  hosts, then four in ``preview_quad``'s, the rest one by one) equals ``preview_point`` point by
  point for rows inside the table, near both ends (the general path), for point counts with
  every remainder modulo eight and four and fewer than four, and written into float32 and
  float64 outputs at an offset; both lane widths are also checked directly, whatever the host.
* The preview-follower acting on float32 observations (no float64 copy, entries converted as
  read) gives the actions, commands and disturbances of acting on a float64 copy; a bad
  observation raises before any row state changes (the noise stream is not consumed).
"""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

from fatigue_sim import DriverParams, PreviewFollowerDriver, PreviewGrid, Road
from fatigue_sim import _kernels as K
from fatigue_sim.drivers._pf_step import first_nonfinite_row, obs_fp
from fatigue_sim.envs import LaneFollowingVectorEnv


@njit(cache=False, nogil=True, _nrt=False)
def _rows_no_nrt(RX, RY, RTX, RTY, n, ds, s, u, dtau, M, FR, out, o0):
    """preview_row as the env kernels compile it (no reference counting, one loop over rows)."""
    for b in range(s.shape[0]):
        K.preview_row(RX, RY, RTX, RTY, 0, n, ds, s[b], u[b], dtau, M, FR[b, 0], FR[b, 1],
                      FR[b, 2], FR[b, 3], out, b, o0)


def _reference(road, s, u, dtau, M, FR):
    RX, RY, RTX, RTY = road.table[:4]
    ref = np.empty((s.size, M + 1))
    for b in range(s.size):
        for j in range(M + 1):
            ref[b, j] = K.preview_point(RX, RY, RTX, RTY, 0, road.n_knots, road.ds, s[b], u[b],
                                        j * dtau, FR[b, 0], FR[b, 1], FR[b, 2], FR[b, 3])
    return ref


@pytest.mark.parametrize(("dtau", "M"), [(0.05, 60), (0.02, 150), (0.1, 4), (0.1, 7), (0.1, 6),
                                         (0.1, 11), (0.1, 14), (0.2, 2), (0.5, 0)])
def test_preview_row_fast_path_is_bit_identical(dtau, M):
    # M + 1 points: 61 = 7 octs + a quad + 1, 151 = 18 octs + a quad + 3, 5, 8, 7, 12, 15, and
    # fewer than one quad (on a host without AVX-512 the same counts cover the quads' remainders)
    road = Road.preset("large_curvature", seed=2)
    horizon = M * dtau
    rng = np.random.default_rng(1)
    far = 40.0 * horizon
    # inside the table, near the start, across the end (general path) and beyond both ends
    s = np.concatenate((rng.uniform(0.5, road.length - far, 300),
                        rng.uniform(-5.0, 2.0, 20), road.length - rng.uniform(0.0, far, 40),
                        [0.0, 1e-9, road.length, road.length + 3.0]))
    u = rng.uniform(1.0, 40.0, s.size)
    RX, RY, RTX, RTY = (np.ascontiguousarray(a) for a in road.table[:4])
    FR = np.array([K.road_frame(RX, RY, RTX, RTY, 0, road.n_knots, road.ds, x) for x in s])
    ref = _reference(road, s, u, dtau, M, FR)
    for dtype, o0 in ((np.float64, 0), (np.float64, 7), (np.float32, 7)):
        out = np.full((s.size, o0 + M + 1), np.nan, dtype=dtype)
        _rows_no_nrt(RX, RY, RTX, RTY, road.n_knots, road.ds, s, u, dtau, M, FR, out, o0)
        assert out[:, o0:].tobytes() == ref.astype(dtype).tobytes()
        assert np.isnan(out[:, :o0]).all()  # nothing written before the offset


@njit(cache=False, nogil=True)
def _lanes(width, RX, RY, RTX, RTY, j0, s, u, dtau, ds, cx, cy, tx, ty, out):
    inv = 1.0 / ds
    if width == 8:
        out[:] = K.preview_oct(RX, RY, RTX, RTY, 0, j0, s, u, dtau, inv, ds, cx, cy, tx, ty)
    else:
        out[:4] = K.preview_quad(RX, RY, RTX, RTY, 0, j0, s, u, dtau, inv, ds, cx, cy, tx, ty)


@pytest.mark.parametrize("width", [4, 8])
def test_both_lane_widths_are_bit_identical_on_any_host(width):
    road = Road.preset("paper", seed=5)
    RX, RY, RTX, RTY = (np.ascontiguousarray(a) for a in road.table[:4])
    rng = np.random.default_rng(width)
    out = np.empty(8)
    for _ in range(200):
        s, u, dtau = rng.uniform(1.0, road.length - 200.0), rng.uniform(1.0, 40.0), 0.05
        j0 = int(rng.integers(0, 60))
        cx, cy, tx, ty = K.road_frame(RX, RY, RTX, RTY, 0, road.n_knots, road.ds, s)
        _lanes(width, RX, RY, RTX, RTY, j0, s, u, dtau, road.ds, cx, cy, tx, ty, out)
        ref = [K.preview_point(RX, RY, RTX, RTY, 0, road.n_knots, road.ds, s, u,
                               (j0 + k) * dtau, cx, cy, tx, ty) for k in range(width)]
        assert out[:width].tobytes() == np.array(ref).tobytes()


def test_obs_fp_equals_profile_fp_of_a_float64_copy():
    rng = np.random.default_rng(3)
    grid = PreviewGrid()
    obs32 = rng.normal(0.0, 3.0, (50, 7 + grid.M + 1)).astype(np.float32)
    obs64 = obs32.astype(np.float64)
    for tp in np.linspace(grid.tp_range[0], grid.tp_range[1], 37):
        for b in range(obs32.shape[0]):
            ref = K.profile_fp(obs64[b, 7:], tp, grid.dtau)
            assert obs_fp(obs32[b], tp, grid.dtau) == ref
            assert obs_fp(obs64[b], tp, grid.dtau) == ref


def test_first_nonfinite_row():
    a = np.zeros((5, 68), dtype=np.float32)
    assert first_nonfinite_row(a) == -1
    a[3, 60] = np.inf
    a[4, 0] = np.nan
    assert first_nonfinite_row(a) == 3
    assert first_nonfinite_row(a[4:].astype(np.float64)) == 0


def _drive(dtype_cast, form):
    """Actions, commands and noises of a noisy preview-follower over 300 steps (past the
    256-sample noise block) with autoresets, fed observations cast by ``dtype_cast``."""
    n = 6
    env = LaneFollowingVectorEnv(num_envs=n, duration=2.0, road_seed=None)
    drv = PreviewFollowerDriver(DriverParams(1.2, 0.15, 0.25, 0.01), form=form,
                                blend=0.5).bind(env)
    obs, _ = env.reset(seed=4)
    drv.reset(seed=9, num_envs=n)
    out = []
    done = np.zeros(n, dtype=bool)
    for _ in range(300):
        if done.any():
            drv.reset_rows(done)
        a = drv.act_batch(dtype_cast(obs))
        out.append(np.concatenate((a[:, 0].astype(np.float64), drv.last_delta_cmd,
                                   drv.last_noise)))
        obs, _, term, trunc, _ = env.step(a)
        done = term | trunc
    return np.array(out)


@pytest.mark.parametrize("form", ["neural", "correction"])
def test_preview_follower_on_float32_obs_equals_float64_copy(form):
    a32 = _drive(lambda o: o, form)  # the env's float32 observation as it is
    a64 = _drive(lambda o: o.astype(np.float64), form)
    assert a32.tobytes() == a64.tobytes()
    afortran = _drive(lambda o: np.asfortranarray(o), form)  # non-C-contiguous input
    assert afortran.tobytes() == a32.tobytes()
    assert np.abs(a32[:, 12:]).max() > 0.0  # the disturbance is on


def test_bad_obs_raises_before_the_state_changes():
    env = LaneFollowingVectorEnv(num_envs=3, duration=2.0, road_seed=0)
    drv = PreviewFollowerDriver(DriverParams(1.2, 0.15, 0.25, 0.01)).bind(env)
    obs, _ = env.reset(seed=0)
    ref = PreviewFollowerDriver(DriverParams(1.2, 0.15, 0.25, 0.01)).bind(env)
    drv.reset(seed=1, num_envs=3)
    ref.reset(seed=1, num_envs=3)
    first = drv.act_batch(obs)
    assert first.tobytes() == ref.act_batch(obs).tobytes()
    for bad in (np.nan, np.inf, -np.inf):
        o = obs.copy()
        o[2, 30] = bad
        with pytest.raises(ValueError, match="finite"):
            drv.act_batch(o)
    # the failed calls consumed no normal and stored no command: both drivers agree on
    assert drv.act_batch(obs).tobytes() == ref.act_batch(obs).tobytes()
    assert drv.last_noise.tobytes() == ref.last_noise.tobytes()
    # other dtypes are taken as float64
    assert drv.act_batch(obs.astype(np.float16).astype(np.float64)).shape == (3, 1)
    with pytest.raises(ValueError, match="finite"):
        drv.act_batch(np.full((3, obs.shape[1]), np.nan, dtype=np.float16))


def test_speed_pool_shares_copies_and_rebuilds():
    from fatigue_sim.envs.core import SpeedPool

    L = 50
    pool = SpeedPool(4, L)
    shared = np.linspace(10.0, 20.0, L)
    shared.setflags(write=False)  # as road_speed_steps' cached profiles
    pool.set_row(0, shared)
    pool.set_row(1, shared)
    assert pool.size == L and pool.UI[0, 0] == pool.UI[1, 0]  # stored once
    pool.set_row(2, 13.5)
    pool.set_row(3, 13.5)
    assert pool.size == L + 1 and tuple(pool.UI[2]) == (L, 0)  # a constant: one entry
    user = np.linspace(5.0, 6.0, L)
    pool.set_row(3, user)
    user[:] = 99.0  # the row keeps the values it was given
    np.testing.assert_array_equal(pool.row(3), np.linspace(5.0, 6.0, L))
    rng = np.random.default_rng(0)
    expect = {0: shared.copy(), 1: shared.copy(), 2: np.full(L, 13.5),
              3: np.linspace(5.0, 6.0, L)}
    for _ in range(500):  # many resets with fresh profiles: rebuilds keep every row's values
        b = int(rng.integers(4))
        if rng.random() < 0.5:
            v = float(rng.uniform(5.0, 30.0))
            pool.set_row(b, v)
            expect[b] = np.full(L, v)
        else:
            arr = rng.uniform(5.0, 30.0, L)
            pool.set_row(b, arr)
            expect[b] = arr.copy()
        for r, e in expect.items():
            assert pool.row(r).tobytes() == e.tobytes()
    assert pool.data.size <= 16 * L  # bounded by a few times what the rows use
    with pytest.raises(ValueError, match="entries"):
        pool.set_row(0, np.ones(L + 1))


def test_env_rows_read_their_speeds_from_the_pool():
    per_env = [{"speed": None}, {"speed": 14.0}, {"speed": np.linspace(10.0, 20.0, 30)},
               {"speed": (15.0, 30.0)}]
    venv = LaneFollowingVectorEnv(num_envs=4, per_env=per_env, duration=0.5, road_seed=0,
                                  dtype="float64")
    venv.reset(seed=1)
    for _ in range(120):  # several episodes each: resets reuse and rebuild the pool
        _, _, _, _, info = venv.step(np.zeros((4, 1)))
        core = venv._core
        for b in range(4):
            u = core.speeds.row(b)
            k = int(core.IST[b, 0])
            assert info["u"][b] == u[k]
    assert venv._core.speeds.row(1)[0] == 14.0
    assert np.all(venv._core.speeds.row(2)[29:] == 20.0)  # held at the last value
    assert venv._core.speeds.row(2).size == 51


def test_cached_driver_terms_follow_parameter_and_speed_changes():
    """pf_act keeps the speed-dependent terms per row while u and the parameters stay; a change
    of either (as a DriftingPolicy makes every step) recomputes them: the actions equal those
    of a driver whose cache is cleared before every step."""
    n = 4
    env = LaneFollowingVectorEnv(num_envs=n, duration=3.0, road_seed=None, dtype="float64")
    cached = PreviewFollowerDriver(DriverParams(1.2, 0.15, 0.25, 0.0)).bind(env)
    fresh = PreviewFollowerDriver(DriverParams(1.2, 0.15, 0.25, 0.0)).bind(env)
    obs, _ = env.reset(seed=2)
    cached.reset(seed=0, num_envs=n)
    fresh.reset(seed=0, num_envs=n)
    rng = np.random.default_rng(5)
    for k in range(250):
        if k % 7 == 3:  # drift the parameters of some rows, as DriftingPolicy does
            rows = rng.random(n) < 0.5
            tp = rng.uniform(0.8, 1.6, n)
            for d in (cached, fresh):
                d._rt.rows["DP"][rows, 0] = tp[rows]
        if fresh.num_rows:
            fresh._rt.rows["KEY"][:] = np.nan
        a = cached.act_batch(obs)
        assert a.tobytes() == fresh.act_batch(obs).tobytes()
        assert cached.last_delta_cmd.tobytes() == fresh.last_delta_cmd.tobytes()
        obs = env.step(a)[0]


def test_returned_observations_and_info_are_never_written_again():
    """The vector env hands out its output arrays without a copy and writes new ones next
    step, so what a caller holds stays as it was (steps, autoresets, partial resets)."""
    venv = LaneFollowingVectorEnv(num_envs=3, duration=0.3, road_seed=0)
    obs, info = venv.reset(seed=0)
    held = [(obs, obs.copy(), info["y"], info["y"].copy())]
    rng = np.random.default_rng(0)
    for k in range(80):  # several autoresets (30-step episodes)
        if k == 40:
            obs, info = venv.reset(options={"reset_mask": [True, False, False], "y0": 0.2})
            assert obs[1].tobytes() == held[-1][1][1].tobytes()  # unmasked rows kept
        else:
            obs, _, _, _, info = venv.step(rng.uniform(-0.05, 0.05, (3, 1)))
        held.append((obs, obs.copy(), info["y"], info["y"].copy()))
        assert np.isfinite(obs).all() and np.isfinite(info["y"]).all()
    for o, o_copy, y, y_copy in held:
        assert o.tobytes() == o_copy.tobytes() and y.tobytes() == y_copy.tobytes()
