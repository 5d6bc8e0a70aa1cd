"""Numba step kernels of the lane-following envs for rows whose plant is a ComplexVehicle.

The same row layout as :mod:`fatigue_sim.envs._step` (``ST``, ``IST``, ``CFG``, ``OBS``,
``INFO``) plus the complex car's own arrays: ``PC[b]`` its packed parameters
(:data:`fatigue_sim._complex_kernels.PARAM_NAMES` then the adapter's), ``SPIN[b]`` its wheel-spin
stiffness constant, ``ZC[b]`` its augmented state (the first ``n_library_states + 1`` entries;
``ZC0[b]`` the trimmed state a reset starts from) and ``XINFO[b]`` the complex extras
(:data:`XINFO_KEYS`). Every step calls the functions of :mod:`fatigue_sim._complex_kernels`
(``rk4_step``, ``adapter_dynamics``, ``lateral_acceleration``, ``substeps_at``) and of
:mod:`fatigue_sim._kernels` in exactly the order of ``closed_loop_complex_kernel`` (the closed
loop of :func:`fatigue_sim.simulate_complex.simulate_complex`), with the agent's action in place
of the driver model: the car is placed on the road by the rigid motion of that kernel, sensed
with the previous steering held (its actual forward speed, lateral velocity and the a_y of the
plant), advanced with RK4 substeps from the step's lowest speed (the tyre relay's dyadic
substeps for MB), and the station guess moved by ``next_station``. The observed speed and the
preview profile use the car's *actual* forward speed, as the driver of ``simulate_complex``
senses it; the speed pool ``UP, UI`` (:func:`fatigue_sim.envs._step.speed_at`) holds the
reference speeds the speed controller follows.

The row loops allocate the RK4 workspaces (and ``rk4_step`` its relay buffer), so unlike the
linear kernels they are compiled with numba's runtime; they still release the GIL.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import _complex_kernels as CK
from .. import _kernels as K
from . import _step as S

K.drop_stale_cache(__file__, K.__file__, CK.__file__, S.__file__)

_JIT = {"cache": True, "nogil": True}
_INLINE = {"nogil": True, "inline": "always"}

XINFO_KEYS: tuple[str, ...] = ("delta_rw", "roll", "u_ref")
"""Complex extras in ``info`` (as :data:`fatigue_sim.simulate_complex.EXTRAS`): front road-wheel
angle [rad], sprung-mass roll angle [rad] (0 for STD), the reference speed [m/s]."""
N_XINFO = len(XINFO_KEYS)
NZ_MAX = CK.N_STATE_MB + 1
"""Columns of ``ZC``: the largest augmented state (MB's 29 states and the speed integral)."""


@njit(**_INLINE)
def _du_ref(UP, UI, b, k, n_phys, dt):
    """Reference acceleration on [t_k, t_k+1) (the last interval's beyond the end)."""
    kk = k if k < n_phys else n_phys - 1
    return (S.speed_at(UP, UI, b, kk + 1) - S.speed_at(UP, UI, b, kk)) / dt


@njit(**_INLINE)
def _sense(b, RX, RY, RTX, RTY, RK, RI, RF, UP, UI, ST, IST, CFG, PC, ZC, XINFO, z, f):
    """Step 1 at t_k: pose, body velocities, projection (guess ST[S]), ẏ and the plant's a_y
    with the previous steering held. Returns the car's forward speed u [m/s]."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    P = PC[b]
    k = IST[b, S.I_K]
    X, Y, psi = CK.pose(z, P)
    u, v, r = CK.body_velocity(z, P)
    c = math.cos(psi)
    sn = math.sin(psi)
    s, lat, tx, ty, cx, cy = K.project(RX, RY, RTX, RTY, RK, off, n, ds, X, Y, ST[b, S.S_S])
    cos_he, sin_he = K.heading_terms(c, sn, tx, ty)
    ST[b, S.S_X] = X
    ST[b, S.S_Y] = Y
    ST[b, S.S_PSI] = psi
    ST[b, S.S_C] = c
    ST[b, S.S_SN] = sn
    ST[b, S.S_V] = v
    ST[b, S.S_R] = r
    ST[b, S.S_S] = s
    ST[b, S.S_LAT] = lat
    ST[b, S.S_TX] = tx
    ST[b, S.S_TY] = ty
    ST[b, S.S_CX] = cx
    ST[b, S.S_CY] = cy
    ST[b, S.S_YD] = u * sin_he + v * cos_he
    n_phys = int(CFG[S.CFG_MAX_STEPS]) * int(CFG[S.CFG_REPEAT])
    uk = S.speed_at(UP, UI, b, k)
    CK.adapter_dynamics(z, ST[b, S.S_DSW], uk, _du_ref(UP, UI, b, k, n_phys, CFG[S.CFG_DT]), P,
                        f)
    ST[b, S.S_YDD] = CK.lateral_acceleration(z, f, P)
    XINFO[b, 0] = z[2]
    XINFO[b, 1] = CK.roll_angle(z, P)
    XINFO[b, 2] = uk
    return u


@njit(**_JIT)
def _reset_row(b, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, INIT, CFG, LO, HI, OBS, INFO,
               PC, ZC, ZC0, XINFO, f):
    """Initial state as closed_loop_complex_kernel: the trimmed car moved rigidly onto the road
    at s0 with offset y0 and heading error h0 (K.initial_pose is that motion)."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    z = ZC[b]
    for i in range(ZC.shape[1]):
        z[i] = ZC0[b, i]
    s0 = INIT[b, 0]
    X, Y, psi, _c, _sn = K.initial_pose(RX, RY, RTX, RTY, off, n, ds, s0, INIT[b, 1],
                                        INIT[b, 2])
    z[0] = X
    z[1] = Y
    z[4] = psi
    ST[b, S.S_S] = s0
    ST[b, S.S_DSW] = 0.0
    ST[b, S.S_UM] = -1.0
    IST[b, S.I_K] = 0
    IST[b, S.I_STEPS] = 0
    IST[b, S.I_DIV] = 0
    u = _sense(b, RX, RY, RTX, RTY, RK, RI, RF, UP, UI, ST, IST, CFG, PC, ZC, XINFO, z, f)
    S.observe_at(b, RX, RY, RTX, RTY, RK, RS, RI, RF, u, ST, IST, CFG, LO, HI, OBS, INFO)


@njit(**_JIT)
def _step_row(b, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, ACT, CFG, LO, HI, OBS, INFO,
              REW, TERM, TRUNC, PC, SPIN, ZC, XINFO, u_floor, f, k1, k2, k3, k4, zt):
    """One environment step of a complex row: hold ACT[b] for `repeat` physics steps (advance
    the plant, then sense), then observe; reward, termination, truncation as the linear rows,
    and termination when the car's speed falls below ``u_floor`` (simulate_complex freezes the
    episode there)."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    length = RF[b, 1]
    dt = CFG[S.CFG_DT]
    repeat = int(CFG[S.CFG_REPEAT])
    hw = CFG[S.CFG_HALF_WIDTH]
    horizon = CFG[S.CFG_HORIZON]
    P = PC[b]
    spin = SPIN[b]
    z = ZC[b]
    nz = CK.n_library_states(P) + 1
    dsw = ACT[b]
    dsw_prev = ST[b, S.S_DSW]
    term = False
    trunc = False
    ysum = 0.0
    nsub_done = 0
    u = CK.body_velocity(z, P)[0]
    for _ in range(repeat):
        k = IST[b, S.I_K]
        X = ST[b, S.S_X]
        Y = ST[b, S.S_Y]
        # substeps from this step's lowest speed (the stiffness grows as 1/u)
        uk = S.speed_at(UP, UI, b, k)
        uk1 = S.speed_at(UP, UI, b, k + 1)
        nsub = CK.substeps_at(spin, 0.95 * min(u, uk, uk1), dt)
        CK.rk4_step(z, dsw, uk, uk1, dt, nsub, P, k1, k2, k3, k4, zt)
        finite = True
        for i in range(nz):
            if not math.isfinite(z[i]):
                finite = False
        if not finite:
            IST[b, S.I_DIV] = 1  # ST keeps the last finite state (info shows it)
            term = True
            break
        Xn, Yn, _psin = CK.pose(z, P)
        ST[b, S.S_S] = K.next_station(RK, off, n, ds, ST[b, S.S_S], ST[b, S.S_LAT], X, Y, Xn, Yn,
                                      ST[b, S.S_TX], ST[b, S.S_TY])
        ST[b, S.S_DSW] = dsw
        IST[b, S.I_K] = k + 1
        u = _sense(b, RX, RY, RTX, RTY, RK, RI, RF, UP, UI, ST, IST, CFG, PC, ZC, XINFO, z, f)
        lat = ST[b, S.S_LAT]
        if not (math.isfinite(lat) and math.isfinite(ST[b, S.S_S])
                and math.isfinite(ST[b, S.S_YD]) and math.isfinite(ST[b, S.S_YDD])):
            IST[b, S.I_DIV] = 1
            term = True
            break
        q = lat / hw
        ysum += q * q
        nsub_done += 1
        cos_he = K.heading_terms(ST[b, S.S_C], ST[b, S.S_SN], ST[b, S.S_TX], ST[b, S.S_TY])[0]
        if (abs(lat) > hw or abs(ST[b, S.S_YDD]) > CFG[S.CFG_MAX_AY]
                or cos_he < CFG[S.CFG_COS_MAX_HE] or not u >= u_floor):
            term = True
            break
        # the preview runs at the car's actual speed
        if ST[b, S.S_S] + u * horizon >= length:
            trunc = True
            break
    IST[b, S.I_STEPS] += 1
    if IST[b, S.I_STEPS] >= int(CFG[S.CFG_MAX_STEPS]):
        trunc = True
    rate = (dsw - dsw_prev) / (repeat * dt * CFG[S.CFG_RATE_REF])
    mean_y = ysum / nsub_done if nsub_done > 0 else 1.0
    REW[b] = CFG[S.CFG_ALIVE] - CFG[S.CFG_W_OFFSET] * mean_y - CFG[S.CFG_W_RATE] * rate * rate
    TERM[b] = term
    TRUNC[b] = trunc
    S.observe_at(b, RX, RY, RTX, RTY, RK, RS, RI, RF, u, ST, IST, CFG, LO, HI, OBS, INFO)


@njit(**_JIT)
def reset_rows(rows, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, INIT, CFG, LO, HI, OBS,
               INFO, PC, ZC, ZC0, XINFO):
    """Initialise the complex rows listed in ``rows``."""
    f = np.empty(ZC.shape[1])
    for i in range(rows.shape[0]):
        _reset_row(rows[i], RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, INIT, CFG, LO, HI,
                   OBS, INFO, PC, ZC, ZC0, XINFO, f)


@njit(**_JIT)
def step_range(lo, hi, active, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, ACT, CFG, LO,
               HI, OBS, INFO, REW, TERM, TRUNC, PC, SPIN, ZC, XINFO, u_floor):
    """Step the complex rows lo..hi-1 with ``active[b]`` (releases the GIL; chunks of rows run
    in threads as the linear kernel's)."""
    nz = ZC.shape[1]
    f = np.empty(nz)
    k1 = np.empty(nz)
    k2 = np.empty(nz)
    k3 = np.empty(nz)
    k4 = np.empty(nz)
    zt = np.empty(nz)
    for b in range(lo, hi):
        if active[b]:
            _step_row(b, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, ACT, CFG, LO, HI, OBS,
                      INFO, REW, TERM, TRUNC, PC, SPIN, ZC, XINFO, u_floor, f, k1, k2, k3, k4,
                      zt)


__all__ = ["NZ_MAX", "N_XINFO", "XINFO_KEYS", "reset_rows", "step_range"]
