"""Numba step kernels of the lane-following environments.

The physics is not reimplemented here: every kernel calls the functions of
:mod:`fatigue_sim._kernels` (``initial_pose``, ``project``, ``heading_terms``, ``lateral_accel``,
``half_step_map``, ``vehicle_advance``, ``next_station``, ``section_at``, ``preview_row``;
compiled inline, see :func:`fatigue_sim._kernels.drop_stale_cache`) in exactly the order of
``closed_loop_kernel`` (DESIGN.md §3.3), with the agent's action in place of the driver model.
Roads are concatenated into one set of knot arrays ``RX, RY, RTX, RTY, RK, RS`` (x, y, unit
tangent, curvature, section code), passed as separate contiguous arrays: slicing rows of a 2-D
table inside the loops costs reference counting on every call. Speeds u(t_k) come from one pool
``UP`` (row b reads ``UP[UI[b, 0] + k * UI[b, 1]]``, :func:`speed_at`): rows on the same road
profile share one copy, a constant speed is one entry with stride 0, and a reset copies nothing
(:class:`fatigue_sim.envs.core.SpeedPool`).
One row of the state arrays is one environment; the single env is the one-row case of the same
code, so a vector env's sub-env and a single env agree bit for bit.

State columns (``ST``, float64) and integer state (``IST``) are listed below; ``CFG`` holds the
scalar settings (see ``CFG_*``); ``INFO`` is (N_INFO, rows), one row per key of INFO_KEYS.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import _kernels as K

K.drop_stale_cache(__file__, K.__file__)

_JIT = {"cache": True, "nogil": True}
_INLINE = {"nogil": True, "inline": "always"}
# the row loops allocate nothing: compiled without numba's runtime, they keep no reference
# counts on the arrays handed to the inlined helpers (see fatigue_sim._kernels._NO_NRT)
_NO_NRT = {**_JIT, "_nrt": False}

# ST columns
(S_X, S_Y, S_PSI, S_C, S_SN, S_V, S_R, S_S, S_LAT, S_TX, S_TY, S_CX, S_CY, S_DSW, S_UM,
 S_E0, S_E1, S_E2, S_E3, S_E4, S_E5, S_YD, S_YDD) = range(23)
N_ST = 23
# IST columns: physics step index k, environment steps taken, diverged flag
I_K, I_STEPS, I_DIV = range(3)
N_IST = 3
# CFG entries
(CFG_DT, CFG_DTAU, CFG_M, CFG_REPEAT, CFG_HALF_WIDTH, CFG_MAX_STEPS, CFG_W_OFFSET, CFG_W_RATE,
 CFG_RATE_REF, CFG_HORIZON, CFG_ALIVE, CFG_MAX_AY, CFG_COS_MAX_HE) = range(13)
N_CFG = 13
# INFO rows (true state after the step, float64): INFO[i, b] is key i of row b (one
# contiguous array per key, so that a vector env's info needs no transposition)
INFO_KEYS: tuple[str, ...] = ("t", "s", "u", "y", "ydot", "yddot", "heading_error", "X", "Y",
                              "psi", "v", "r", "section")
N_INFO = len(INFO_KEYS)


@njit(**_INLINE)
def speed_at(UP, UI, b, k):
    """u(t_k) [m/s] of row b: ``UP[UI[b, 0] + k * UI[b, 1]]`` (the speed pool of
    :class:`fatigue_sim.envs.core.SpeedPool`; stride 0 for a constant speed)."""
    return UP[np.uint64(UI[b, 0] + k * UI[b, 1])]  # >= 0 by construction


@njit(**_INLINE)
def _sense(b, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST):
    """Step 1 of §3.3 at t_k: project onto the road (guess ST[S]), lateral velocity, a_y."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    s, lat, tx, ty, cx, cy = K.project(RX, RY, RTX, RTY, RK, off, n,
                                       ds, ST[b, S_X], ST[b, S_Y], ST[b, S_S])
    u = speed_at(UP, UI, b, IST[b, I_K])
    c = ST[b, S_C]
    sn = ST[b, S_SN]
    v = ST[b, S_V]
    ST[b, S_S] = s
    ST[b, S_LAT] = lat
    ST[b, S_TX] = tx
    ST[b, S_TY] = ty
    ST[b, S_CX] = cx
    ST[b, S_CY] = cy
    cos_he, sin_he = K.heading_terms(c, sn, tx, ty)
    ST[b, S_YD] = u * sin_he + v * cos_he
    ST[b, S_YDD] = K.lateral_accel(VP[b], v, ST[b, S_R], ST[b, S_DSW], u)


@njit(**_INLINE)
def _clip(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(**_INLINE)
def _observe(b, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, CFG, LO, HI, OBS,
             INFO):
    """Write the observation (clipped to its bounds) and the true state of row b."""
    observe_at(b, RX, RY, RTX, RTY, RK, RS, RI, RF, speed_at(UP, UI, b, IST[b, I_K]), ST, IST,
               CFG, LO, HI, OBS, INFO)


@njit(**_INLINE)
def observe_at(b, RX, RY, RTX, RTY, RK, RS, RI, RF, u, ST, IST, CFG, LO, HI, OBS, INFO):
    """:func:`_observe` with the forward speed u [m/s] given (the complex rows' actual speed)."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    k = IST[b, I_K]
    s = ST[b, S_S]
    tx = ST[b, S_TX]
    ty = ST[b, S_TY]
    cx = ST[b, S_CX]
    cy = ST[b, S_CY]
    c = ST[b, S_C]
    sn = ST[b, S_SN]
    head = K.heading_error(c, sn, tx, ty)
    OBS[b, 0] = _clip(ST[b, S_LAT], LO[0], HI[0])
    OBS[b, 1] = _clip(ST[b, S_YD], LO[1], HI[1])
    OBS[b, 2] = _clip(ST[b, S_YDD], LO[2], HI[2])
    OBS[b, 3] = _clip(head, LO[3], HI[3])
    OBS[b, 4] = _clip(ST[b, S_R], LO[4], HI[4])
    OBS[b, 5] = _clip(u, LO[5], HI[5])
    OBS[b, 6] = _clip(ST[b, S_DSW], LO[6], HI[6])
    K.preview_row(RX, RY, RTX, RTY, off, n, ds, s, u, CFG[CFG_DTAU], int(CFG[CFG_M]), cx, cy,
                  tx, ty, OBS, b, 7)
    INFO[0, b] = k * CFG[CFG_DT]
    INFO[1, b] = s
    INFO[2, b] = u
    INFO[3, b] = ST[b, S_LAT]
    INFO[4, b] = ST[b, S_YD]
    INFO[5, b] = ST[b, S_YDD]
    INFO[6, b] = head
    INFO[7, b] = ST[b, S_X]
    INFO[8, b] = ST[b, S_Y]
    INFO[9, b] = ST[b, S_PSI]
    INFO[10, b] = ST[b, S_V]
    INFO[11, b] = ST[b, S_R]
    INFO[12, b] = K.section_at(RS, off, n, ds, s)


@njit(**_INLINE)
def _reset_row(b, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST, INIT, CFG, LO, HI,
               OBS, INFO):
    """Initial state as closed_loop_kernel: on the road at s0, offset y0, heading error h0."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    s0 = INIT[b, 0]
    X, Y, psi, c, sn = K.initial_pose(RX, RY, RTX, RTY, off, n, ds, s0, INIT[b, 1], INIT[b, 2])
    ST[b, S_X] = X
    ST[b, S_Y] = Y
    ST[b, S_PSI] = psi
    ST[b, S_C] = c
    ST[b, S_SN] = sn
    ST[b, S_V] = 0.0
    ST[b, S_R] = 0.0
    ST[b, S_S] = s0
    ST[b, S_DSW] = 0.0
    ST[b, S_UM] = -1.0
    IST[b, I_K] = 0
    IST[b, I_STEPS] = 0
    IST[b, I_DIV] = 0
    _sense(b, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST)
    _observe(b, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, CFG, LO, HI, OBS, INFO)


@njit(**_INLINE)
def _step_row(b, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST, ACT, CFG, LO, HI, OBS,
              INFO, REW, TERM, TRUNC):
    """One environment step of row b: hold ACT[b] (steering-wheel angle, rad) for `repeat`
    physics steps (§3.3 steps 5-6 then 1), then observe; reward, termination, truncation."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    length = RF[b, 1]
    dt = CFG[CFG_DT]
    repeat = int(CFG[CFG_REPEAT])
    hw = CFG[CFG_HALF_WIDTH]
    horizon = CFG[CFG_HORIZON]
    vp = VP[b]
    dsw = ACT[b]
    dsw_prev = ST[b, S_DSW]
    term = False
    trunc = False
    ysum = 0.0
    nsub = 0
    for _ in range(repeat):
        k = IST[b, I_K]
        u = speed_at(UP, UI, b, k)
        u1 = speed_at(UP, UI, b, k + 1)
        um = 0.5 * (u + u1)
        if um != ST[b, S_UM]:
            e = K.half_step_map(vp, um, dt)
            ST[b, S_E0] = e[0]
            ST[b, S_E1] = e[1]
            ST[b, S_E2] = e[2]
            ST[b, S_E3] = e[3]
            ST[b, S_E4] = e[4]
            ST[b, S_E5] = e[5]
            ST[b, S_UM] = um
        E = (ST[b, S_E0], ST[b, S_E1], ST[b, S_E2], ST[b, S_E3], ST[b, S_E4], ST[b, S_E5])
        X = ST[b, S_X]
        Y = ST[b, S_Y]
        Xn, Yn, psin, cn, snn, vn, rn = K.vehicle_advance(E, X, Y, ST[b, S_PSI], ST[b, S_C],
                                                          ST[b, S_SN], ST[b, S_V], ST[b, S_R],
                                                          dsw, u, u1, dt)
        if not (math.isfinite(Xn) and math.isfinite(Yn) and math.isfinite(psin)
                and math.isfinite(vn) and math.isfinite(rn)):
            IST[b, I_DIV] = 1  # frozen at the last finite state
            term = True
            break
        ST[b, S_S] = K.next_station(RK, off, n, ds, ST[b, S_S], ST[b, S_LAT], X, Y, Xn, Yn,
                                    ST[b, S_TX], ST[b, S_TY])
        ST[b, S_X] = Xn
        ST[b, S_Y] = Yn
        ST[b, S_PSI] = psin
        ST[b, S_C] = cn
        ST[b, S_SN] = snn
        ST[b, S_V] = vn
        ST[b, S_R] = rn
        ST[b, S_DSW] = dsw
        IST[b, I_K] = k + 1
        _sense(b, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST)
        lat = ST[b, S_LAT]
        if not (math.isfinite(lat) and math.isfinite(ST[b, S_S]) and math.isfinite(ST[b, S_YD])
                and math.isfinite(ST[b, S_YDD])):
            IST[b, I_DIV] = 1
            term = True
            break
        q = lat / hw
        ysum += q * q
        nsub += 1
        # off the road, or diverged as simulate() defines it (|a_y|, heading error)
        cos_he = K.heading_terms(ST[b, S_C], ST[b, S_SN], ST[b, S_TX], ST[b, S_TY])[0]
        if (abs(lat) > hw or abs(ST[b, S_YDD]) > CFG[CFG_MAX_AY]
                or cos_he < CFG[CFG_COS_MAX_HE]):
            term = True
            break
        if ST[b, S_S] + u1 * horizon >= length:
            trunc = True
            break
    IST[b, I_STEPS] += 1
    if IST[b, I_STEPS] >= int(CFG[CFG_MAX_STEPS]):
        trunc = True
    rate = (dsw - dsw_prev) / (repeat * dt * CFG[CFG_RATE_REF])
    mean_y = ysum / nsub if nsub > 0 else 1.0
    REW[b] = CFG[CFG_ALIVE] - CFG[CFG_W_OFFSET] * mean_y - CFG[CFG_W_RATE] * rate * rate
    TERM[b] = term
    TRUNC[b] = trunc
    _observe(b, RX, RY, RTX, RTY, RK, RS, RI, RF, UP, UI, ST, IST, CFG, LO, HI, OBS, INFO)


@njit(**_NO_NRT)
def reset_rows(rows, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST, INIT, CFG, LO, HI,
               OBS, INFO):
    """Initialise the rows listed in ``rows``."""
    for i in range(rows.shape[0]):
        _reset_row(rows[i], RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST, INIT, CFG, LO,
                   HI, OBS, INFO)


@njit(**_NO_NRT)
def step_range(lo, hi, active, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST, ACT, CFG,
               LO, HI, OBS, INFO, REW, TERM, TRUNC):
    """Step the rows lo..hi-1 with ``active[b]``: the single env (0, 1), a vector env's rows or
    a chunk of them (the kernel releases the GIL and never enters numba's threading layer, so
    chunks run in threads on any layer)."""
    for b in range(lo, hi):
        if active[b]:
            _step_row(b, RX, RY, RTX, RTY, RK, RS, RI, RF, VP, UP, UI, ST, IST, ACT, CFG, LO, HI,
                      OBS, INFO, REW, TERM, TRUNC)

