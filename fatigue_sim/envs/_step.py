"""Numba step kernels of the lane-following environments.

The physics is not reimplemented here: every kernel calls the functions of
:mod:`fatigue_sim._kernels` (``road_frame``, ``project``, ``road_curvature``, ``preview_point``,
``lateral_accel``, ``half_step_map``, ``vehicle_advance``) in exactly the order of
``closed_loop_kernel`` (DESIGN.md §3.3), with the agent's action in place of the driver model.
Roads are concatenated in one table ``RT[c, k]`` (rows x, y, tx, ty, κ, section over knots k).
One row of the state arrays is one environment; the single env is the one-row case of the same
code, so a vector env's sub-env and a single env agree bit for bit.

State columns (``ST``, float64) and integer state (``IST``) are listed below; ``CFG`` holds the
scalar settings (see ``CFG_*``).
"""

from __future__ import annotations

import math

from numba import njit, prange

from .. import _kernels as K

_JIT = {"cache": True, "nogil": True}

# ST columns
(S_X, S_Y, S_PSI, S_C, S_SN, S_V, S_R, S_S, S_LAT, S_TX, S_TY, S_CX, S_CY, S_DSW, S_UM,
 S_E0, S_E1, S_E2, S_E3, S_E4, S_E5, S_YD, S_YDD) = range(23)
N_ST = 23
# IST columns: physics step index k, environment steps taken, diverged flag
I_K, I_STEPS, I_DIV = range(3)
N_IST = 3
# CFG entries
(CFG_DT, CFG_DTAU, CFG_M, CFG_REPEAT, CFG_HALF_WIDTH, CFG_MAX_STEPS, CFG_W_OFFSET, CFG_W_RATE,
 CFG_RATE_REF, CFG_HORIZON, CFG_ALIVE) = range(11)
N_CFG = 11
# INFO columns (true state after the step, float64)
INFO_KEYS: tuple[str, ...] = ("t", "s", "u", "y", "ydot", "yddot", "heading_error", "X", "Y",
                              "psi", "v", "r", "section")
N_INFO = len(INFO_KEYS)


@njit(**_JIT)
def _sense(b, RT, RI, RF, VP, U, ST, IST):
    """Step 1 of §3.3 at t_k: project onto the road (guess ST[S]), lateral velocity, a_y."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    st = ST[b]
    s, lat, tx, ty, cx, cy = K.project(RT[0], RT[1], RT[2], RT[3], RT[4], off, n,
                                       ds, st[S_X], st[S_Y], st[S_S])
    u = U[b, IST[b, I_K]]
    c = st[S_C]
    sn = st[S_SN]
    v = st[S_V]
    st[S_S] = s
    st[S_LAT] = lat
    st[S_TX] = tx
    st[S_TY] = ty
    st[S_CX] = cx
    st[S_CY] = cy
    st[S_YD] = u * (sn * tx - c * ty) + v * (c * tx + sn * ty)
    st[S_YDD] = K.lateral_accel(VP[b], v, st[S_R], st[S_DSW], u)


@njit(**_JIT)
def preview_row(RT, off, n, ds, s, u, dtau, M, cx, cy, tx, ty, out, o0, LO, HI):
    """out[o0 + j] = P(j·dtau), j = 0..M, clipped to [LO, HI][o0 + j].

    Bit for bit ``_kernels.preview_point(..., s, u, j * dtau, cx, cy, tx, ty)`` (tested in
    ``tests/test_env_kernels.py``): the same arithmetic as ``road_eval`` (cubic Hermite on the
    knot table, straight extension beyond the ends), written without early returns so that the
    loop over preview points pipelines (≈ 3.5× faster than calling ``preview_point`` per point,
    which dominated the vector env's step).
    """
    last = off + n - 1
    xe = RT[0, last]
    ye = RT[1, last]
    txe = RT[2, last]
    tye = RT[3, last]
    xb = RT[0, off]
    yb = RT[1, off]
    txb = RT[2, off]
    tyb = RT[3, off]
    send = (n - 1) * ds
    for jj in range(M + 1):
        sp = s + u * (jj * dtau)
        q = sp / ds
        i = int(q)
        ic = i
        if ic < 0:
            ic = 0
        elif ic > n - 2:
            ic = n - 2
        t = q - i
        t2 = t * t
        omt = 1.0 - t
        h00 = (1.0 + 2.0 * t) * omt * omt
        h10 = t * omt * omt
        h01 = t2 * (3.0 - 2.0 * t)
        h11 = t2 * (t - 1.0)
        j = off + ic
        x = h00 * RT[0, j] + h10 * ds * RT[2, j] + h01 * RT[0, j + 1] + h11 * ds * RT[2, j + 1]
        y = h00 * RT[1, j] + h10 * ds * RT[3, j] + h01 * RT[1, j + 1] + h11 * ds * RT[3, j + 1]
        if i >= n - 1:
            e = sp - send
            x = xe + e * txe
            y = ye + e * tye
        if sp <= 0.0:
            x = xb + sp * txb
            y = yb + sp * tyb
        p = (y - cy) * tx - (x - cx) * ty
        k = o0 + jj
        lo = LO[k]
        hi = HI[k]
        if p < lo:
            p = lo
        elif p > hi:
            p = hi
        out[k] = p


@njit(**_JIT)
def _clip(x, lo, hi):
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit(**_JIT)
def _observe(b, RT, RI, RF, U, ST, IST, CFG, LO, HI, OBS, INFO):
    """Write the observation (clipped to its bounds) and the true state of row b."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    st = ST[b]
    k = IST[b, I_K]
    u = U[b, k]
    s = st[S_S]
    tx = st[S_TX]
    ty = st[S_TY]
    cx = st[S_CX]
    cy = st[S_CY]
    c = st[S_C]
    sn = st[S_SN]
    head = math.atan2(sn * tx - c * ty, c * tx + sn * ty)
    o = OBS[b]
    o[0] = _clip(st[S_LAT], LO[0], HI[0])
    o[1] = _clip(st[S_YD], LO[1], HI[1])
    o[2] = _clip(st[S_YDD], LO[2], HI[2])
    o[3] = _clip(head, LO[3], HI[3])
    o[4] = _clip(st[S_R], LO[4], HI[4])
    o[5] = _clip(u, LO[5], HI[5])
    o[6] = _clip(st[S_DSW], LO[6], HI[6])
    preview_row(RT, off, n, ds, s, u, CFG[CFG_DTAU], int(CFG[CFG_M]), cx, cy, tx, ty, o, 7,
                LO, HI)
    inf = INFO[b]
    inf[0] = k * CFG[CFG_DT]
    inf[1] = s
    inf[2] = u
    inf[3] = st[S_LAT]
    inf[4] = st[S_YD]
    inf[5] = st[S_YDD]
    inf[6] = head
    inf[7] = st[S_X]
    inf[8] = st[S_Y]
    inf[9] = st[S_PSI]
    inf[10] = st[S_V]
    inf[11] = st[S_R]
    ki = int(s / ds)
    if ki < 0:
        ki = 0
    elif ki > n - 1:
        ki = n - 1
    inf[12] = RT[5, off + ki]


@njit(**_JIT)
def _reset_row(b, RT, RI, RF, VP, U, ST, IST, INIT, CFG, LO, HI, OBS, INFO):
    """Initial state as closed_loop_kernel: on the road at s0, offset y0, heading error h0."""
    off = RI[b, 0]
    n = RI[b, 1]
    ds = RF[b, 0]
    s0 = INIT[b, 0]
    y0 = INIT[b, 1]
    cx, cy, tx, ty = K.road_frame(RT[0], RT[1], RT[2], RT[3], off, n, ds, s0)
    st = ST[b]
    st[S_X] = cx - y0 * ty
    st[S_Y] = cy + y0 * tx
    psi = math.atan2(ty, tx) + INIT[b, 2]
    st[S_PSI] = psi
    st[S_C] = math.cos(psi)
    st[S_SN] = math.sin(psi)
    st[S_V] = 0.0
    st[S_R] = 0.0
    st[S_S] = s0
    st[S_DSW] = 0.0
    st[S_UM] = -1.0
    IST[b, I_K] = 0
    IST[b, I_STEPS] = 0
    IST[b, I_DIV] = 0
    _sense(b, RT, RI, RF, VP, U, ST, IST)
    _observe(b, RT, RI, RF, U, ST, IST, CFG, LO, HI, OBS, INFO)


@njit(**_JIT)
def _step_row(b, RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM, TRUNC):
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
    st = ST[b]
    vp = VP[b]
    dsw = ACT[b]
    dsw_prev = st[S_DSW]
    term = False
    trunc = False
    ysum = 0.0
    nsub = 0
    for _ in range(repeat):
        k = IST[b, I_K]
        u = U[b, k]
        u1 = U[b, k + 1]
        um = 0.5 * (u + u1)
        if um != st[S_UM]:
            e = K.half_step_map(vp, um, dt)
            st[S_E0] = e[0]
            st[S_E1] = e[1]
            st[S_E2] = e[2]
            st[S_E3] = e[3]
            st[S_E4] = e[4]
            st[S_E5] = e[5]
            st[S_UM] = um
        E = (st[S_E0], st[S_E1], st[S_E2], st[S_E3], st[S_E4], st[S_E5])
        X = st[S_X]
        Y = st[S_Y]
        Xn, Yn, psin, cn, snn, vn, rn = K.vehicle_advance(E, X, Y, st[S_PSI], st[S_C], st[S_SN],
                                                          st[S_V], st[S_R], dsw, u, u1, dt)
        if not (math.isfinite(Xn) and math.isfinite(Yn) and math.isfinite(psin)
                and math.isfinite(vn) and math.isfinite(rn)):
            IST[b, I_DIV] = 1  # frozen at the last finite state
            term = True
            break
        # next projection guess: the along-track displacement (as closed_loop_kernel)
        s = st[S_S]
        den = 1.0 - K.road_curvature(RT[4], off, n, ds, s) * st[S_LAT]
        if den < 0.2:
            den = 0.2
        st[S_S] = s + ((Xn - X) * st[S_TX] + (Yn - Y) * st[S_TY]) / den
        st[S_X] = Xn
        st[S_Y] = Yn
        st[S_PSI] = psin
        st[S_C] = cn
        st[S_SN] = snn
        st[S_V] = vn
        st[S_R] = rn
        st[S_DSW] = dsw
        IST[b, I_K] = k + 1
        _sense(b, RT, RI, RF, VP, U, ST, IST)
        lat = st[S_LAT]
        if not (math.isfinite(lat) and math.isfinite(st[S_S]) and math.isfinite(st[S_YD])
                and math.isfinite(st[S_YDD])):
            IST[b, I_DIV] = 1
            term = True
            break
        q = lat / hw
        ysum += q * q
        nsub += 1
        if abs(lat) > hw:
            term = True
            break
        if st[S_S] + U[b, k + 1] * horizon >= length:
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
    _observe(b, RT, RI, RF, U, ST, IST, CFG, LO, HI, OBS, INFO)


@njit(**_JIT)
def reset_rows(rows, RT, RI, RF, VP, U, ST, IST, INIT, CFG, LO, HI, OBS, INFO):
    """Initialise the rows listed in ``rows``."""
    for i in range(rows.shape[0]):
        _reset_row(rows[i], RT, RI, RF, VP, U, ST, IST, INIT, CFG, LO, HI, OBS, INFO)


@njit(**_JIT)
def step_one(RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM, TRUNC):
    """Step row 0 (the single environment)."""
    _step_row(0, RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM, TRUNC)


@njit(**_JIT)
def step_serial(active, RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM,
                TRUNC):
    """Step every row with ``active[b]``, one after the other."""
    for b in range(active.shape[0]):
        if active[b]:
            _step_row(b, RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM,
                      TRUNC)


@njit(parallel=True, **_JIT)
def step_parallel(active, RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM,
                  TRUNC):
    """Step every row with ``active[b]``, rows in parallel (rows are independent)."""
    for b in prange(active.shape[0]):
        if active[b]:
            _step_row(b, RT, RI, RF, VP, U, ST, IST, ACT, CFG, LO, HI, OBS, INFO, REW, TERM,
                      TRUNC)
