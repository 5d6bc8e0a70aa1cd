"""Numba kernels of the open-loop replay (DESIGN.md §4), vectorised over a population.

The replay is steps 1–4 of DESIGN.md §3.3 run on the *measured* signals of a record with a
candidate θ = (T_p, T_h, t_d). It calls the very functions of :mod:`fatigue_sim._kernels` that the
closed-loop kernel calls (``catmull_rom`` as ``profile_fp`` uses it, ``neural_command`` /
``correction_command``, the arithmetic of ``delayed_command``) with the same arguments, so that at
the true θ of a linear-car record the replayed steering equals the recorded ``delta_cmd`` bit for
bit and the residual equals the recorded disturbance to rounding.

Layout (why it is fast). Per candidate, everything but the lag filter is a function of the sample
index alone: the command c_k (preview interpolation, eq. 3) and the delayed command c(t_k − t_d)
are computed per candidate in loops over time that LLVM vectorises (contiguous rows of the
transposed preview profile, ``BLOCK`` samples at a time). The lag δ_k = α δ_{k−1} + (1 − α) ĉ_k
is a serial recurrence per candidate, but independent across candidates: it runs with the
candidate index as the inner, contiguous loop, so the SIMD lanes carry different candidates.
Both orders evaluate each expression exactly as the scalar kernel does (no ``fastmath``, no
reassociation), so the results are bit-identical to the closed-loop arithmetic; only the
division-by-zero check is dropped (``error_model="numpy"``, which lets the loops vectorise; the
divisors are ≥ 0.05 s and the positive gain G_ay here).

The delay index: ⌊k − d⌋ (d = t_d/dt) equals k − ⌈d⌉ for every k < 2²⁰ when d is farther than
1e-9 from an integer (the rounding of k − d is below 2⁻³³); the interpolation then reads the
command history at a fixed offset (contiguous loads). Otherwise the index is computed per sample,
as in the closed loop.

Everything that does not depend on θ is precomputed per record by the caller: the preview profile
P_k(τ_j), the driver's vehicle coefficients (G_ay, T1, Ty1) per step (from
``_kernels.driver_vehicle_coeffs``), the cost masks and the exact discretisation of the
vehicle-channel error dynamics (4 states: y, ψ, v, r).

:func:`jacobian_kernel` propagates forward-mode derivatives ∂/∂(T_p, T_h, t_d) through the same
replay (exact derivatives of the piecewise-smooth replay: Catmull–Rom is C¹ in its parameter), for
least squares and the profile likelihood.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .. import _kernels as K

K.drop_stale_cache(__file__, K.__file__)
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
_INLINE = {**_JIT, "inline": "always"}
_NO_NRT = {**_JIT, "_nrt": False}  # nothing allocated inside; the caller owns the arrays

BLOCK = 256
"""Samples per block: the per-candidate command history and the lag's input of one block stay in
the core's L2 cache for a population of ~100."""

# rows of the per-step input matrix STEP (N_STEP_ROWS, N)
S_Y, S_YD, S_YDD, S_G, S_T1, S_TY1, S_DSW = range(7)
N_STEP_ROWS = 7
_FAR = 1 << 20  # records at least this long take the general delay index


@njit(**_JIT)
def driver_coeffs_many(dp, pv, U, G, T1, TY1):
    """(G_ay, T1, Ty1) of the driver's internal model per step, exactly as the simulator has."""
    for k in range(U.shape[0]):
        g, t1, ty1 = K.driver_vehicle_coeffs(dp, pv, U[k])
        G[k] = g
        T1[k] = t1
        TY1[k] = ty1


@njit(**_INLINE)
def delay_shift(d, n):
    """m with ⌊k − d⌋ = k − m for all 0 ≤ k < n, or 0 when that is not guaranteed."""
    m = math.ceil(d)
    f = m - d
    if n < _FAR and 1e-9 < f < 1.0 - 1e-9:
        return m
    return 0


@njit(**_INLINE)
def delay_shift_exact(d, n):
    """:func:`delay_shift`, and also m = d when d is an integer: k − d is then exact, so
    ⌊k − d⌋ = k − d and the stencil parameter is 0.0 on both of :func:`_delayed`'s paths (the
    same bits). RCQGA puts about half of its candidates on a bound, where t_d/dt is an
    integer (0.05 s, 0.70 s at dt = 0.01 s). The Jacobian keeps :func:`delay_shift`: its two
    paths differ in the last bits of ∂ĉ/∂t_d."""
    m = math.ceil(d)
    if m == d and m >= 2:
        return m
    return delay_shift(d, n)


@njit(**_INLINE)
def _profile_rows(PT, Tp, dtau):
    """The four grid rows and the parameter of ``profile_fp``'s Catmull-Rom stencil at T_p."""
    q = Tp / dtau
    j = int(q)
    t = q - j
    jm = j - 1 if j >= 1 else PT.shape[0] - 1  # profile_fp's P[j - 1] wraps for j = 0
    return jm, j, t


@njit(**_INLINE)
def _uniform(STEP, i0, nb):
    """Whether rows i0..i0+nb−1 of STEP hold one G_ay, T1 and Ty1 (the speed did not change)."""
    g = STEP[S_G, i0]
    a = STEP[S_T1, i0]
    y = STEP[S_TY1, i0]
    same = True
    for kk in range(i0, i0 + nb):
        same &= (STEP[S_G, kk] == g) & (STEP[S_T1, kk] == a) & (STEP[S_TY1, kk] == y)
    return same


@njit(**_INLINE)
def _commands(PT, STEP, i0, nb, form, Tp, Th, td, blend, dtau, dt, out, ysp, uniform):
    """out[kk] = c_{k0+kk}, the driver's command from the measured signals of rows i0 + kk.

    ``ysp``: the correction form's previous ÿ* (NaN at a record's start); returns the last one.
    ``uniform``: :func:`_uniform` of the block (the same for every candidate).
    """
    jm, j, t = _profile_rows(PT, Tp, dtau)
    i1 = i0 + nb
    P0 = PT[jm, i0:i1]
    P1 = PT[j, i0:i1]
    P2 = PT[j + 1, i0:i1]
    P3 = PT[j + 2, i0:i1]
    Y = STEP[S_Y, i0:i1]
    YD = STEP[S_YD, i0:i1]
    YDD = STEP[S_YDD, i0:i1]
    G = STEP[S_G, i0:i1]
    T1 = STEP[S_T1, i0:i1]
    TY1 = STEP[S_TY1, i0:i1]
    if form == K.FORM_NEURAL:
        if uniform:
            # constant speed over the block (every gentle-road record): eq. 3's gains are
            # the same numbers at every sample, so they are computed once (two divisions
            # per candidate-step fewer, same bits)
            _K0, w4, gain = K.driver_gains(Tp, Th, td, G[0], T1[0], TY1[0])
            for kk in range(nb):
                fp = K.catmull_rom(P0[kk], P1[kk], P2[kk], P3[kk], t)
                out[kk] = K.neural_from_gains(Tp, w4, gain, fp, Y[kk], YD[kk], YDD[kk])
            return ysp
        for kk in range(nb):
            fp = K.catmull_rom(P0[kk], P1[kk], P2[kk], P3[kk], t)
            out[kk] = K.neural_command(Tp, Th, td, G[kk], T1[kk], TY1[kk], fp, Y[kk], YD[kk],
                                       YDD[kk])
        return ysp
    for kk in range(nb):
        fp = K.catmull_rom(P0[kk], P1[kk], P2[kk], P3[kk], t)
        c, ysp = K.correction_command(Tp, Th, td, blend, G[kk], T1[kk], TY1[kk], fp, Y[kk],
                                      YD[kk], ysp, dt)
        out[kk] = c
    return ysp


@njit(**_INLINE)
def _delayed(h, o, k0, nb, d, m, oma, out):
    """out[kk] = (1 − α) c(t_k − t_d) for k = k0 + kk, with h[o + j − k0] = c_j (0 for j < 0).

    The arithmetic of ``_kernels.delayed_command`` (q = k − d, j = ⌊q⌋, t = q − j).
    """
    if m > 0:
        # j = k − m: the stencil is four shifted views of the history (contiguous loads)
        b = o - m
        h0 = h[b - 1:b - 1 + nb]
        h1 = h[b:b + nb]
        h2 = h[b + 1:b + 1 + nb]
        h3 = h[b + 2:b + 2 + nb]
        for kk in range(nb):
            k = k0 + kk
            q = k - d
            t = q - (k - m)
            out[kk] = oma * K.catmull_rom(h0[kk], h1[kk], h2[kk], h3[kk], t)
    else:
        for kk in range(nb):
            k = k0 + kk
            q = k - d
            j = math.floor(q)
            t = q - j
            b = o + j - k0
            out[kk] = oma * K.catmull_rom(h[b - 1], h[b], h[b + 1], h[b + 2], t)


@njit(**_INLINE)
def _lag4(UT, AL, DL, S0, q, nb, DSW, M):
    """Lag, residual and cost of candidates q..q+3 over one block: four independent chains in
    one loop (the latency of one chain would leave the core idle)."""
    u0 = UT[q]
    u1 = UT[q + 1]
    u2 = UT[q + 2]
    u3 = UT[q + 3]
    a0 = AL[q]
    a1 = AL[q + 1]
    a2 = AL[q + 2]
    a3 = AL[q + 3]
    x0 = DL[q]
    x1 = DL[q + 1]
    x2 = DL[q + 2]
    x3 = DL[q + 3]
    s0 = S0[q]
    s1 = S0[q + 1]
    s2 = S0[q + 2]
    s3 = S0[q + 3]
    for kk in range(nb):
        dsw = DSW[kk]
        w = M[kk]
        x0 = a0 * x0 + u0[kk]
        r0 = dsw - x0
        s0 += w * (r0 * r0)
        x1 = a1 * x1 + u1[kk]
        r1 = dsw - x1
        s1 += w * (r1 * r1)
        x2 = a2 * x2 + u2[kk]
        r2 = dsw - x2
        s2 += w * (r2 * r2)
        x3 = a3 * x3 + u3[kk]
        r3 = dsw - x3
        s3 += w * (r3 * r3)
    DL[q] = x0
    DL[q + 1] = x1
    DL[q + 2] = x2
    DL[q + 3] = x3
    S0[q] = s0
    S0[q + 1] = s1
    S0[q + 2] = s2
    S0[q + 3] = s3


@njit(**_INLINE)
def _lag1(UT, AL, DL, S0, q, nb, DSW, M):
    """:func:`_lag4` for one candidate."""
    u = UT[q]
    a = AL[q]
    x = DL[q]
    s = S0[q]
    for kk in range(nb):
        x = a * x + u[kk]
        r = DSW[kk] - x
        s += M[kk] * (r * r)
    DL[q] = x
    S0[q] = s


@njit(**_INLINE)
def _lag_paper1(UT, AL, ST, q, nb, i0, STEP, MASK, RESTART, PHI, GAM, CAY, DAY, want_res, RT,
                EAYT, EYT, col):
    """Lag, residual, vehicle-channel errors and sums of one candidate over a block (state in
    registers; the arithmetic of the population loop in :func:`_chunk`)."""
    u = UT[q]
    a = AL[q]
    x = ST[0, q]
    s0 = ST[1, q]
    s1 = ST[2, q]
    s2 = ST[3, q]
    e0 = ST[4, q]
    e1 = ST[5, q]
    e2 = ST[6, q]
    e3 = ST[7, q]
    rp = ST[8, q]
    for kk in range(nb):
        i = i0 + kk
        x = a * x + u[kk]
        r = STEP[S_DSW, i] - x
        s0 += MASK[0, i] * (r * r)
        if RESTART[i]:
            e0 = 0.0
            e1 = 0.0
            e2 = 0.0
            e3 = 0.0
            rp = 0.0
        eay = CAY[i, 2] * e2 + CAY[i, 3] * e3 + DAY[i] * rp
        s1 += MASK[1, i] * (eay * eay)
        s2 += MASK[2, i] * (e0 * e0)
        if want_res:
            RT[i, col] = r
            EAYT[i, col] = eay
            EYT[i, col] = e0
        n0 = e0 + PHI[i, 0, 1] * e1 + PHI[i, 0, 2] * e2 + PHI[i, 0, 3] * e3 + GAM[i, 0] * r
        n1 = e1 + PHI[i, 1, 2] * e2 + PHI[i, 1, 3] * e3 + GAM[i, 1] * r
        n2 = PHI[i, 2, 2] * e2 + PHI[i, 2, 3] * e3 + GAM[i, 2] * r
        n3 = PHI[i, 3, 2] * e2 + PHI[i, 3, 3] * e3 + GAM[i, 3] * r
        e0 = n0
        e1 = n1
        e2 = n2
        e3 = n3
        rp = r
    ST[0, q] = x
    ST[1, q] = s0
    ST[2, q] = s1
    ST[3, q] = s2
    ST[4, q] = e0
    ST[5, q] = e1
    ST[6, q] = e2
    ST[7, q] = e3
    ST[8, q] = rp


LANES = 128
"""Candidates of one vectorised group of the J_E filter (:func:`_lag_paper_lanes`)."""


@njit(**_INLINE)
def _lag_paper_lanes(U, AL, ST, SV, q, g, nb, i0, STEP, MASK, RESTART, PHI, GAM, CAY, DAY):
    """The J_E hot path of candidates q..q+g−1 (g ≤ ``LANES``) over one block: the population
    loop's arithmetic, vectorised over the candidates. The state lives in ``SV`` (9·LANES) with
    its rows at a compile-time stride: LLVM then sees that the stores of one row never reach
    another and vectorises without run-time alias checks (with nine state arrays it needed
    more checks than it will emit, and the loop stayed scalar)."""
    G = LANES
    # slices, not ST[c, q + l]: numba wraps negative indices, which made q + l a gather
    ALq = AL[q:q + g]
    for c in range(9):
        src = ST[c, q:q + g]
        dst = SV[c * G:c * G + g]
        for l in range(g):
            dst[l] = src[l]
    for kk in range(nb):
        i = i0 + kk
        dsw = STEP[S_DSW, i]
        w0 = MASK[0, i]
        if RESTART[i]:
            for l in range(4 * G, 9 * G):
                SV[l] = 0.0
        w1 = MASK[1, i]
        w2 = MASK[2, i]
        c2 = CAY[i, 2]
        c3 = CAY[i, 3]
        day = DAY[i]
        f01 = PHI[i, 0, 1]
        f02 = PHI[i, 0, 2]
        f03 = PHI[i, 0, 3]
        f12 = PHI[i, 1, 2]
        f13 = PHI[i, 1, 3]
        f22 = PHI[i, 2, 2]
        f23 = PHI[i, 2, 3]
        f32 = PHI[i, 3, 2]
        f33 = PHI[i, 3, 3]
        g0 = GAM[i, 0]
        g1 = GAM[i, 1]
        g2 = GAM[i, 2]
        g3 = GAM[i, 3]
        Ur = U[kk, q:q + g]
        for l in range(g):
            x = ALq[l] * SV[l] + Ur[l]
            SV[l] = x
            r = dsw - x
            SV[G + l] += w0 * (r * r)
            e0 = SV[4 * G + l]
            e1 = SV[5 * G + l]
            e2 = SV[6 * G + l]
            e3 = SV[7 * G + l]
            eay = c2 * e2 + c3 * e3 + day * SV[8 * G + l]
            SV[2 * G + l] += w1 * (eay * eay)
            SV[3 * G + l] += w2 * (e0 * e0)
            SV[4 * G + l] = e0 + f01 * e1 + f02 * e2 + f03 * e3 + g0 * r
            SV[5 * G + l] = e1 + f12 * e2 + f13 * e3 + g1 * r
            SV[6 * G + l] = f22 * e2 + f23 * e3 + g2 * r
            SV[7 * G + l] = f32 * e2 + f33 * e3 + g3 * r
            SV[8 * G + l] = r
    for c in range(9):
        src = SV[c * G:c * G + g]
        dst = ST[c, q:q + g]
        for l in range(g):
            dst[l] = src[l]


@njit(**_INLINE)
def _history_window(TH, p0, p1, dt):
    """Samples of command history a block needs before its first sample (max over candidates)."""
    w = 4
    for p in range(p0, p1):
        w = max(w, int(math.ceil(TH[p, 2] / dt)) + 4)
    return w


@njit(**_INLINE)
def _chunk(p0, p1, r0, r1, TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK, paper, RESTART,
           PHI, GAM, CAY, DAY, want_res, RT, EAYT, EYT, SSE):
    """Candidates p0 ≤ p < p1 over records r0 ≤ j < r1 (pooled): SSE[p] and optional errors."""
    pc = p1 - p0
    W = _history_window(TH, p0, p1, dt)
    _chunk_body(p0, p1, r0, r1, TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK, paper, RESTART,
                PHI, GAM, CAY, DAY, want_res, RT, EAYT, EYT, SSE, W, np.zeros((pc, W + BLOCK)),
                np.empty((pc, BLOCK)), np.empty((BLOCK, pc)), np.empty((5, pc)),
                np.empty(pc, dtype=np.int64), np.zeros((9, pc)), np.empty(9 * LANES))


@njit(**_NO_NRT)
def _chunk_body(p0, p1, r0, r1, TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK, paper, RESTART,
                PHI, GAM, CAY, DAY, want_res, RT, EAYT, EYT, SSE, W, H, UT, U, CW, MS, ST, SV):
    """:func:`_chunk` with its workspaces: the command histories H (zeroed), the lag inputs
    UT and U (its transpose), per-candidate constants CW, delay shifts MS, the state ST
    (zeroed; δ, the three sums, e = (y, ψ, v, r) errors, previous residual) and SV
    (:func:`_lag_paper_lanes`). Compiled without reference counts: a plain compiled loop pays
    two atomic operations per array view it hands to an inlined helper, and this one hands
    over about twenty per candidate and block (docs/design-notes.md, "Serial kernels without
    reference counts")."""
    pc = p1 - p0
    AL = CW[0]
    OMA = CW[1]
    DD = CW[2]
    YSP = CW[3]
    DL = ST[0]
    S0 = ST[1]
    S1 = ST[2]
    S2 = ST[3]
    E0 = ST[4]
    E1 = ST[5]
    E2 = ST[6]
    E3 = ST[7]
    RP = ST[8]
    for q in range(pc):
        alpha = math.exp(-dt / TH[p0 + q, 1])
        AL[q] = alpha
        OMA[q] = 1.0 - alpha
        DD[q] = TH[p0 + q, 2] / dt
    for j in range(r0, r1):
        a = ROFF[j]
        n = ROFF[j + 1] - a
        for q in range(pc):
            MS[q] = delay_shift_exact(DD[q], n)
            YSP[q] = np.nan
        H[:, :] = 0.0
        DL[:] = 0.0
        for c in range(4, 9):
            ST[c, :] = 0.0
        for k0 in range(0, n, BLOCK):
            nb = min(BLOCK, n - k0)
            i0 = a + k0
            # per candidate, vectorised over time: commands, then the delayed, scaled command
            uniform = _uniform(STEP, i0, nb)
            for q in range(pc):
                p = p0 + q
                h = H[q]
                YSP[q] = _commands(PT, STEP, i0, nb, form, TH[p, 0], TH[p, 1], TH[p, 2], blend,
                                   dtau, dt, h[W:W + nb], YSP[q], uniform)
                _delayed(h, W, k0, nb, DD[q], MS[q], OMA[q], UT[q])
                for kk in range(W):  # the last W commands, for the next block
                    h[kk] = h[nb + kk]
            if not paper and not want_res:  # the hot path: the δ_sw cost alone
                DSWb = STEP[S_DSW, i0:i0 + nb]
                Mb = MASK[0, i0:i0 + nb]
                q = 0
                while q + 4 <= pc:
                    _lag4(UT, AL, DL, S0, q, nb, DSWb, Mb)
                    q += 4
                while q < pc:
                    _lag1(UT, AL, DL, S0, q, nb, DSWb, Mb)
                    q += 1
                continue
            if paper and not want_res and pc >= 4:  # the hot path of J_E
                for q in range(pc):
                    u = UT[q]
                    for kk in range(nb):
                        U[kk, q] = u[kk]
                for q in range(0, pc, LANES):
                    _lag_paper_lanes(U, AL, ST, SV, q, min(LANES, pc - q), nb, i0, STEP, MASK,
                                     RESTART, PHI, GAM, CAY, DAY)
                continue
            if paper and pc < 4:  # too few candidates to fill the vector lanes
                for q in range(pc):
                    _lag_paper1(UT, AL, ST, q, nb, i0, STEP, MASK, RESTART, PHI, GAM, CAY, DAY,
                                want_res, RT, EAYT, EYT, p0 + q)
                continue
            for q in range(pc):
                u = UT[q]
                for kk in range(nb):
                    U[kk, q] = u[kk]
            # per sample, vectorised over candidates: lag, residual, cost
            for kk in range(nb):
                i = i0 + kk
                dsw = STEP[S_DSW, i]
                w0 = MASK[0, i]
                Ur = U[kk]
                if not paper:
                    R = RT[i]
                    for q in range(pc):
                        x = AL[q] * DL[q] + Ur[q]
                        DL[q] = x
                        r = dsw - x
                        S0[q] += w0 * (r * r)
                        R[p0 + q] = r
                    continue
                if RESTART[i]:
                    for c in range(4, 9):
                        ST[c, :] = 0.0
                w1 = MASK[1, i]
                w2 = MASK[2, i]
                c2 = CAY[i, 2]
                c3 = CAY[i, 3]
                day = DAY[i]
                f01 = PHI[i, 0, 1]
                f02 = PHI[i, 0, 2]
                f03 = PHI[i, 0, 3]
                f12 = PHI[i, 1, 2]
                f13 = PHI[i, 1, 3]
                f22 = PHI[i, 2, 2]
                f23 = PHI[i, 2, 3]
                f32 = PHI[i, 3, 2]
                f33 = PHI[i, 3, 3]
                g0 = GAM[i, 0]
                g1 = GAM[i, 1]
                g2 = GAM[i, 2]
                g3 = GAM[i, 3]
                for q in range(pc):
                    x = AL[q] * DL[q] + Ur[q]
                    DL[q] = x
                    r = dsw - x
                    S0[q] += w0 * (r * r)
                    e0 = E0[q]
                    e1 = E1[q]
                    e2 = E2[q]
                    e3 = E3[q]
                    eay = c2 * e2 + c3 * e3 + day * RP[q]
                    S1[q] += w1 * (eay * eay)
                    S2[q] += w2 * (e0 * e0)
                    if want_res:
                        RT[i, p0 + q] = r
                        EAYT[i, p0 + q] = eay
                        EYT[i, p0 + q] = e0
                    E0[q] = e0 + f01 * e1 + f02 * e2 + f03 * e3 + g0 * r
                    E1[q] = e1 + f12 * e2 + f13 * e3 + g1 * r
                    E2[q] = f22 * e2 + f23 * e3 + g2 * r
                    E3[q] = f32 * e2 + f33 * e3 + g3 * r
                    RP[q] = r
    for q in range(pc):
        SSE[p0 + q, 0] = S0[q]
        SSE[p0 + q, 1] = S1[q]
        SSE[p0 + q, 2] = S2[q]


def _replay_kernel(ITEMS, GR, TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK, paper, RESTART,
                   PHI, GAM, CAY, DAY, want_res, RT, EAYT, EYT, SSE):
    """Replay candidates over records; per-channel sums of squares SSE (P, 3).

    Work item w = ITEMS[w] = (g, p0, p1): candidates TH[p0:p1] = (Tp, Th, td) over the records
    GR[g] ≤ j < GR[g+1] of group g, pooled (their sums add). A single objective is one group;
    independent problems (one population per record) are several.

    Per-step arrays hold the records concatenated; record j is rows ROFF[j]..ROFF[j+1]-1.
    PT (M+1, N): the preview profile transposed, PT[j, k] = P_k(τ_j); STEP (7, N): measured y,
    ẏ, ÿ, the driver's vehicle coefficients G_ay, T1, Ty1 and the measured δ_sw (rows ``S_*``);
    MASK (3, N): cost weights per channel (δ_sw, ÿ, y).
    paper: also run the vehicle-channel error filter: RESTART (N,) is 1 where its state restarts
    at zero; PHI (N, 4, 4), GAM (N, 4): exact one-step map of the error state e = (y, ψ, v, r)
    driven by the residual held on [t_k, t_k+1) (its structural zeros, PHI[k, 1:, 0] and
    PHI[k, 2:, 1], are skipped; PHI[k, 0, 0] = PHI[k, 1, 1] = 1 exactly); CAY (N, 4), DAY (N,):
    the a_y error at t_k with the previous residual held (ÿ is sensed with the previous
    steering; CAY[k, :2] = 0).
    want_res: store per-step errors in RT, EAYT, EYT, shape (N, P) (sample-major); else they
    may be (1, 1).

    Output SSE (P, 3): Σ_k MASK[c, k] e_c,k² per channel c = (δ_sw, ÿ, y).
    """
    for w in prange(ITEMS.shape[0]):
        g = ITEMS[w, 0]
        _chunk(ITEMS[w, 1], ITEMS[w, 2], GR[g], GR[g + 1], TH, ROFF, PT, STEP, dt, dtau, form,
               blend, MASK, paper, RESTART, PHI, GAM, CAY, DAY, want_res, RT, EAYT, EYT, SSE)


replay_kernel = njit(parallel=True, **_JIT)(_replay_kernel)
replay_kernel_serial = njit(**_JIT)(_replay_kernel)
"""The same kernel without threads: small populations (a single point, a Jacobian) avoid the
thread start-up and join, which on a busy machine costs a scheduler slice per call."""


# --------------------------------------------------------------------------------------------
# forward-mode derivatives
# --------------------------------------------------------------------------------------------
@njit(**_INLINE)
def catmull_rom_dt(p0, p1, p2, p3, t):
    """d/dt of ``_kernels.catmull_rom``."""
    return 0.5 * ((p2 - p0) + 2.0 * (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t
                  + 3.0 * (3.0 * (p1 - p2) + p3 - p0) * t * t)


@njit(**_INLINE)
def _commands_tangent(PT, STEP, i0, nb, form, Tp, Th, td, blend, dtau, dt, C, CP, CQ, ysp,
                      yspp):
    """C[kk] = c_k (as :func:`_commands`), CP = ∂c/∂T_p, CQ = ∂c/∂T_h = ∂c/∂t_d.

    ``ysp, yspp``: the correction form's previous ÿ* and its T_p-derivative (NaN at a record's
    start); returns the last ones.
    """
    jm, j, t = _profile_rows(PT, Tp, dtau)
    i1 = i0 + nb
    P0 = PT[jm, i0:i1]
    P1 = PT[j, i0:i1]
    P2 = PT[j + 1, i0:i1]
    P3 = PT[j + 2, i0:i1]
    Y = STEP[S_Y, i0:i1]
    YD = STEP[S_YD, i0:i1]
    YDD = STEP[S_YDD, i0:i1]
    G = STEP[S_G, i0:i1]
    T1 = STEP[S_T1, i0:i1]
    TY1 = STEP[S_TY1, i0:i1]
    if form == K.FORM_NEURAL:
        # derivatives need not be bit-exact: reciprocals are hoisted (1/T_q1 = 6 K0/T_p³)
        inv_dtau = 1.0 / dtau
        r3 = 3.0 / Tp
        r6 = 6.0 / (Tp * Tp * Tp)
        for kk in range(nb):
            a0 = P0[kk]
            a1 = P1[kk]
            a2 = P2[kk]
            a3 = P3[kk]
            fp = K.catmull_rom(a0, a1, a2, a3, t)
            fpd = catmull_rom_dt(a0, a1, a2, a3, t) * inv_dtau
            c = K.neural_command(Tp, Th, td, G[kk], T1[kk], TY1[kk], fp, Y[kk], YD[kk], YDD[kk])
            tq = Th + td + T1[kk] - TY1[kk]
            dq = 1.0
            if tq < 0.05:  # driver_gains' floor: no dependence on T_h, t_d there
                tq = 0.05
                dq = 0.0
            K0 = Tp * Tp * Tp / (6.0 * tq)
            gain = 1.0 / (K0 * G[kk])
            C[kk] = c
            CP[kk] = (fpd - YD[kk] + (K0 * r3 - Tp) * YDD[kk]) * gain - c * r3
            CQ[kk] = dq * (c - YDD[kk] * gain * K0) * (K0 * r6)
        return ysp, yspp
    for kk in range(nb):
        a0 = P0[kk]
        a1 = P1[kk]
        a2 = P2[kk]
        a3 = P3[kk]
        fp = K.catmull_rom(a0, a1, a2, a3, t)
        fpd = catmull_rom_dt(a0, a1, a2, a3, t) / dtau
        c, ys = K.correction_command(Tp, Th, td, blend, G[kk], T1[kk], TY1[kk], fp, Y[kk],
                                     YD[kk], ysp, dt)
        ysd = 2.0 * (fpd - YD[kk]) / (Tp * Tp) - 2.0 * ys / Tp
        if ysp != ysp:
            ysp = ys
            yspp = ysd
        tc = td + Th + T1[kk] - TY1[kk] - blend * Tp / 3.0
        C[kk] = c
        CP[kk] = (ysd + (-blend / 3.0) * (ys - ysp) / dt + tc * (ysd - yspp) / dt) / G[kk]
        CQ[kk] = ((ys - ysp) / dt) / G[kk]
        ysp = ys
        yspp = ysd
    return ysp, yspp


@njit(**_INLINE)
def _delayed_tangent(h, hp, hq, o, k0, nb, d, m, oma, dt, U, D, DP, DQ, DT):
    """Delayed command and its derivatives: U = (1 − α) ĉ (as :func:`_delayed`), D = ĉ,
    DP = ∂ĉ/∂T_p, DQ = ∂ĉ/∂T_h, DT = ∂ĉ/∂t_d (∂t/∂t_d = −1/dt in the stencil parameter)."""
    inv_dt = 1.0 / dt
    if m > 0:
        b = o - m
        h0 = h[b - 1:b - 1 + nb]
        h1 = h[b:b + nb]
        h2 = h[b + 1:b + 1 + nb]
        h3 = h[b + 2:b + 2 + nb]
        p0 = hp[b - 1:b - 1 + nb]
        p1 = hp[b:b + nb]
        p2 = hp[b + 1:b + 1 + nb]
        p3 = hp[b + 2:b + 2 + nb]
        q0 = hq[b - 1:b - 1 + nb]
        q1 = hq[b:b + nb]
        q2 = hq[b + 1:b + 1 + nb]
        q3 = hq[b + 2:b + 2 + nb]
        for kk in range(nb):
            k = k0 + kk
            q = k - d
            t = q - (k - m)
            v = K.catmull_rom(h0[kk], h1[kk], h2[kk], h3[kk], t)
            U[kk] = oma * v
            D[kk] = v
            DP[kk] = K.catmull_rom(p0[kk], p1[kk], p2[kk], p3[kk], t)
            dq = K.catmull_rom(q0[kk], q1[kk], q2[kk], q3[kk], t)
            DQ[kk] = dq
            DT[kk] = dq - catmull_rom_dt(h0[kk], h1[kk], h2[kk], h3[kk], t) * inv_dt
        return
    for kk in range(nb):
        k = k0 + kk
        q = k - d
        j = math.floor(q)
        t = q - j
        b = o + j - k0
        c0 = h[b - 1]
        c1 = h[b]
        c2 = h[b + 1]
        c3 = h[b + 2]
        v = K.catmull_rom(c0, c1, c2, c3, t)
        U[kk] = oma * v
        D[kk] = v
        DP[kk] = K.catmull_rom(hp[b - 1], hp[b], hp[b + 1], hp[b + 2], t)
        dq = K.catmull_rom(hq[b - 1], hq[b], hq[b + 1], hq[b + 2], t)
        DQ[kk] = dq
        DT[kk] = dq - catmull_rom_dt(c0, c1, c2, c3, t) / dt


@njit(**_INLINE)
def _accumulate(A, w, v, j0, j1, j2):
    """A += w · (v², v J, J Jᵀ) for one error v with gradient J = (j0, j1, j2)."""
    A[0] += w * (v * v)
    A[1] += w * (v * j0)
    A[2] += w * (v * j1)
    A[3] += w * (v * j2)
    A[4] += w * (j0 * j0)
    A[5] += w * (j0 * j1)
    A[6] += w * (j0 * j2)
    A[7] += w * (j1 * j1)
    A[8] += w * (j1 * j2)
    A[9] += w * (j2 * j2)


@njit(**_INLINE)
def _jac_chunk(p, r0, r1, TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK, paper, RESTART,
               PHI, GAM, CAY, DAY, want_res, RJ, NE, SSE):
    """Candidate p over records r0 ≤ j < r1: errors, their θ-gradients and normal equations."""
    Tp = TH[p, 0]
    Th = TH[p, 1]
    td = TH[p, 2]
    alpha = math.exp(-dt / Th)
    oma = 1.0 - alpha
    dal = alpha * dt / (Th * Th)  # dα/dT_h
    d = td / dt
    W = int(math.ceil(d)) + 4
    h = np.zeros(W + BLOCK)
    hp = np.zeros(W + BLOCK)
    hq = np.zeros(W + BLOCK)
    U = np.empty(BLOCK)
    D = np.empty(BLOCK)
    DP = np.empty(BLOCK)
    DQ = np.empty(BLOCK)
    DT = np.empty(BLOCK)
    A = NE[p]
    A[:, :] = 0.0
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    # δ_sw channel sums in registers: Σw r², Σw r J, Σw J Jᵀ
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    n3 = 0.0
    n4 = 0.0
    n5 = 0.0
    n6 = 0.0
    n7 = 0.0
    n8 = 0.0
    n9 = 0.0
    E = np.zeros((4, 4))  # E[0] the error state e = (y, ψ, v, r); E[1:] its θ-derivatives
    EN = np.zeros((4, 2))
    RPV = np.zeros(4)  # previous residual and its derivatives
    for j in range(r0, r1):
        a = ROFF[j]
        n = ROFF[j + 1] - a
        m = delay_shift(d, n)
        ysp = np.nan
        yspp = np.nan
        h[:] = 0.0
        hp[:] = 0.0
        hq[:] = 0.0
        x = 0.0
        xp = 0.0
        xh = 0.0
        xt = 0.0
        E[:, :] = 0.0
        RPV[:] = 0.0
        for k0 in range(0, n, BLOCK):
            nb = min(BLOCK, n - k0)
            i0 = a + k0
            ysp, yspp = _commands_tangent(PT, STEP, i0, nb, form, Tp, Th, td, blend, dtau, dt,
                                          h[W:W + nb], hp[W:W + nb], hq[W:W + nb], ysp, yspp)
            _delayed_tangent(h, hp, hq, W, k0, nb, d, m, oma, dt, U, D, DP, DQ, DT)
            for kk in range(W):
                h[kk] = h[nb + kk]
                hp[kk] = hp[nb + kk]
                hq[kk] = hq[nb + kk]
            DSW = STEP[S_DSW, i0:i0 + nb]
            M0 = MASK[0, i0:i0 + nb]
            for kk in range(nb):
                xo = x
                x = alpha * x + U[kk]
                xp = alpha * xp + oma * DP[kk]
                xh = alpha * xh + oma * DQ[kk] + dal * (xo - D[kk])
                xt = alpha * xt + oma * DT[kk]
                r = DSW[kk] - x
                w0 = M0[kk]
                s0 += w0 * (r * r)
                j0 = -xp
                j1 = -xh
                j2 = -xt
                n0 += w0 * (r * r)
                n1 += w0 * (r * j0)
                n2 += w0 * (r * j1)
                n3 += w0 * (r * j2)
                n4 += w0 * (j0 * j0)
                n5 += w0 * (j0 * j1)
                n6 += w0 * (j0 * j2)
                n7 += w0 * (j1 * j1)
                n8 += w0 * (j1 * j2)
                n9 += w0 * (j2 * j2)
                if want_res:
                    i = i0 + kk
                    RJ[i, p, 0, 0] = r
                    RJ[i, p, 0, 1] = j0
                    RJ[i, p, 0, 2] = j1
                    RJ[i, p, 0, 3] = j2
                if not paper:
                    continue
                i = i0 + kk
                if RESTART[i]:
                    E[:, :] = 0.0
                    RPV[:] = 0.0
                for c in range(4):  # the value and its three derivatives
                    e0 = E[c, 0]
                    e1 = E[c, 1]
                    e2 = E[c, 2]
                    e3 = E[c, 3]
                    rc = r if c == 0 else (j0 if c == 1 else (j1 if c == 2 else j2))
                    EN[c, 0] = CAY[i, 2] * e2 + CAY[i, 3] * e3 + DAY[i] * RPV[c]
                    EN[c, 1] = e0
                    E[c, 0] = e0 + PHI[i, 0, 1] * e1 + PHI[i, 0, 2] * e2 + PHI[i, 0, 3] * e3 \
                        + GAM[i, 0] * rc
                    E[c, 1] = e1 + PHI[i, 1, 2] * e2 + PHI[i, 1, 3] * e3 + GAM[i, 1] * rc
                    E[c, 2] = PHI[i, 2, 2] * e2 + PHI[i, 2, 3] * e3 + GAM[i, 2] * rc
                    E[c, 3] = PHI[i, 3, 2] * e2 + PHI[i, 3, 3] * e3 + GAM[i, 3] * rc
                    RPV[c] = rc
                eay = EN[0, 0]
                ey = EN[0, 1]
                w1 = MASK[1, i]
                w2 = MASK[2, i]
                s1 += w1 * (eay * eay)
                s2 += w2 * (ey * ey)
                _accumulate(A[1], w1, eay, EN[1, 0], EN[2, 0], EN[3, 0])
                _accumulate(A[2], w2, ey, EN[1, 1], EN[2, 1], EN[3, 1])
                if want_res:
                    for c in range(4):
                        RJ[i, p, 1, c] = EN[c, 0]
                        RJ[i, p, 2, c] = EN[c, 1]
    A[0, 0] = n0
    A[0, 1] = n1
    A[0, 2] = n2
    A[0, 3] = n3
    A[0, 4] = n4
    A[0, 5] = n5
    A[0, 6] = n6
    A[0, 7] = n7
    A[0, 8] = n8
    A[0, 9] = n9
    SSE[p, 0] = s0
    SSE[p, 1] = s1
    SSE[p, 2] = s2


def _jacobian_kernel(ITEMS, GR, TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK, paper,
                     RESTART, PHI, GAM, CAY, DAY, want_res, RJ, NE, SSE):
    """Errors, forward-mode θ-derivatives and normal equations of candidates over records.

    Inputs as :func:`replay_kernel` (ITEMS rows (g, p0, p1)). Outputs: SSE (P, 3) as there (the
    same numbers, bit for bit); NE (P, 3, 10): per channel c = (δ_sw, ÿ, y) the masked sums
    Σ w (v², v J₀, v J₁, v J₂, J₀J₀, J₀J₁, J₀J₂, J₁J₁, J₁J₂, J₂J₂) of the error v and its gradient
    J = ∂v/∂(T_p, T_h, t_d); with ``want_res`` RJ (N, P, 3, 4) holds (v, J) per sample, else it
    may be (1, 1, 1, 1).
    """
    for w in prange(ITEMS.shape[0]):
        g = ITEMS[w, 0]
        for p in range(ITEMS[w, 1], ITEMS[w, 2]):
            _jac_chunk(p, GR[g], GR[g + 1], TH, ROFF, PT, STEP, dt, dtau, form, blend, MASK,
                       paper, RESTART, PHI, GAM, CAY, DAY, want_res, RJ, NE, SSE)


jacobian_kernel = njit(parallel=True, **_JIT)(_jacobian_kernel)
jacobian_kernel_serial = njit(**_JIT)(_jacobian_kernel)


# --------------------------------------------------------------------------------------------
# one point, δ_sw channel only: the many single-point calls of least squares and the profile
# likelihood (ReplayObjective.normal_equations_point)
# --------------------------------------------------------------------------------------------
P_DT, P_DTAU, P_BLEND, P_FORM = range(4)  # entries of jacobian_point_kernel's PRM
N_POINT_WS = 8  # rows of its workspace: h, hp, hq (histories), U, D, DP, DQ, DT


def point_workspace_width(td_max: float, dt: float) -> int:
    """Columns of :func:`jacobian_point_kernel`'s workspace for delays t_d ≤ ``td_max`` [s] at
    the sample period ``dt`` [s]: the longest history window ⌈t_d/dt⌉ + 4, one spare, a block."""
    return int(math.ceil(td_max / dt)) + 5 + BLOCK


F_UNIFORM, F_UNIT = 1, 2  # bits of jacobian_point_kernel's per-block flags


def n_point_blocks(ROFF: np.ndarray) -> int:
    """Blocks of ``BLOCK`` samples of the records with offsets ROFF (each record starts a
    block): the length of :func:`point_block_flags`' FLAGS."""
    return int(sum(-(-int(ROFF[j + 1] - ROFF[j]) // BLOCK) for j in range(len(ROFF) - 1)))


@njit(**_JIT)
def point_block_flags(ROFF, STEP, M0, FLAGS):
    """FLAGS[b] of the blocks of :func:`jacobian_point_kernel` (records in order, blocks of
    ``BLOCK`` samples from each record's start): ``F_UNIFORM`` when (G_ay, T1, Ty1) is the same
    at every sample of the block (:func:`_uniform`), ``F_UNIT`` when every δ_sw weight is 1.0.
    They depend on the objective only, so they are computed once, not per call."""
    b = 0
    for j in range(ROFF.shape[0] - 1):
        a = ROFF[j]
        n = ROFF[j + 1] - a
        for k0 in range(0, n, BLOCK):
            nb = min(BLOCK, n - k0)
            i0 = a + k0
            f = F_UNIFORM if _uniform(STEP, i0, nb) else 0
            ones = True
            for kk in range(i0, i0 + nb):
                ones &= M0[kk] == 1.0
            if ones:
                f |= F_UNIT
            FLAGS[b] = f
            b += 1


@njit(**_INLINE)
def _commands_tangent_point(PT, STEP, i0, nb, form, Tp, Th, td, blend, dtau, dt, C, CP, CQ,
                            ysp, yspp, uniform):
    """:func:`_commands_tangent`, the same numbers bit for bit, with the neural form's gains
    computed once per block when the speed is constant over it (``uniform``, :func:`_uniform`
    of the block): T_q1, K0, the output gain and eq. 3's w4 depend on the sample only through
    (G_ay, T1, Ty1)."""
    if form != K.FORM_NEURAL or not uniform:
        return _commands_tangent(PT, STEP, i0, nb, form, Tp, Th, td, blend, dtau, dt, C, CP, CQ,
                                 ysp, yspp)
    jm, j, t = _profile_rows(PT, Tp, dtau)
    i1 = i0 + nb
    P0 = PT[jm, i0:i1]
    P1 = PT[j, i0:i1]
    P2 = PT[j + 1, i0:i1]
    P3 = PT[j + 2, i0:i1]
    Y = STEP[S_Y, i0:i1]
    YD = STEP[S_YD, i0:i1]
    YDD = STEP[S_YDD, i0:i1]
    g0 = STEP[S_G, i0]
    t10 = STEP[S_T1, i0]
    ty10 = STEP[S_TY1, i0]
    inv_dtau = 1.0 / dtau
    r3 = 3.0 / Tp
    r6 = 6.0 / (Tp * Tp * Tp)
    _K0c, w4, gainc = K.driver_gains(Tp, Th, td, g0, t10, ty10)  # neural_command's gains
    tq = Th + td + t10 - ty10
    dq = 1.0
    if tq < 0.05:
        tq = 0.05
        dq = 0.0
    K0 = Tp * Tp * Tp / (6.0 * tq)
    gain = 1.0 / (K0 * g0)
    kp = K0 * r3 - Tp
    kq = K0 * r6
    for kk in range(nb):
        a0 = P0[kk]
        a1 = P1[kk]
        a2 = P2[kk]
        a3 = P3[kk]
        fp = K.catmull_rom(a0, a1, a2, a3, t)
        fpd = catmull_rom_dt(a0, a1, a2, a3, t) * inv_dtau
        c = K.neural_from_gains(Tp, w4, gainc, fp, Y[kk], YD[kk], YDD[kk])
        C[kk] = c
        CP[kk] = (fpd - YD[kk] + kp * YDD[kk]) * gain - c * r3
        CQ[kk] = dq * (c - YDD[kk] * gain * K0) * kq
    return ysp, yspp


@njit(**_INLINE)
def _delayed_tangent_point(h, hp, hq, o, k0, nb, d, m, oma, dt, U, D, DP, DQ, DT):
    """:func:`_delayed_tangent` with the lag's input products formed here, in the loop over
    samples that vectorises: U = (1 − α) ĉ, D = ĉ, DP, DQ, DT = (1 − α) ∂ĉ/∂(T_p, T_h, t_d)
    (the products the lag recursion of :func:`_jac_chunk` forms, the same bits).

    m > 0: the shifted path of :func:`_delayed_tangent`; m < 0 stands for an integer
    d = −m, where ⌊k − d⌋ = k − d exactly: the general path's stencil then is the history at
    the fixed offset −m (contiguous loads) with parameter 0.0, and the general path's division
    by dt in ∂t/∂t_d is kept (the shifted path's multiplication by 1/dt differs in the last
    bits); m = 0: the general path.
    """
    if m > 0:
        inv_dt = 1.0 / dt
        b = o - m
    elif m < 0:
        inv_dt = 0.0
        b = o + m
    else:
        for kk in range(nb):
            k = k0 + kk
            q = k - d
            j = math.floor(q)
            t = q - j
            b = o + j - k0
            c0 = h[b - 1]
            c1 = h[b]
            c2 = h[b + 1]
            c3 = h[b + 2]
            v = K.catmull_rom(c0, c1, c2, c3, t)
            U[kk] = oma * v
            D[kk] = v
            DP[kk] = oma * K.catmull_rom(hp[b - 1], hp[b], hp[b + 1], hp[b + 2], t)
            dq = K.catmull_rom(hq[b - 1], hq[b], hq[b + 1], hq[b + 2], t)
            DQ[kk] = oma * dq
            DT[kk] = oma * (dq - catmull_rom_dt(c0, c1, c2, c3, t) / dt)
        return
    mm = o - b
    h0 = h[b - 1:b - 1 + nb]
    h1 = h[b:b + nb]
    h2 = h[b + 1:b + 1 + nb]
    h3 = h[b + 2:b + 2 + nb]
    p0 = hp[b - 1:b - 1 + nb]
    p1 = hp[b:b + nb]
    p2 = hp[b + 1:b + 1 + nb]
    p3 = hp[b + 2:b + 2 + nb]
    q0 = hq[b - 1:b - 1 + nb]
    q1 = hq[b:b + nb]
    q2 = hq[b + 1:b + 1 + nb]
    q3 = hq[b + 2:b + 2 + nb]
    if m > 0:
        for kk in range(nb):
            k = k0 + kk
            q = k - d
            t = q - (k - mm)
            v = K.catmull_rom(h0[kk], h1[kk], h2[kk], h3[kk], t)
            U[kk] = oma * v
            D[kk] = v
            DP[kk] = oma * K.catmull_rom(p0[kk], p1[kk], p2[kk], p3[kk], t)
            dq = K.catmull_rom(q0[kk], q1[kk], q2[kk], q3[kk], t)
            DQ[kk] = oma * dq
            DT[kk] = oma * (dq - catmull_rom_dt(h0[kk], h1[kk], h2[kk], h3[kk], t) * inv_dt)
        return
    for kk in range(nb):
        k = k0 + kk
        q = k - d
        t = q - (k - mm)
        v = K.catmull_rom(h0[kk], h1[kk], h2[kk], h3[kk], t)
        U[kk] = oma * v
        D[kk] = v
        DP[kk] = oma * K.catmull_rom(p0[kk], p1[kk], p2[kk], p3[kk], t)
        dq = K.catmull_rom(q0[kk], q1[kk], q2[kk], q3[kk], t)
        DQ[kk] = oma * dq
        DT[kk] = oma * (dq - catmull_rom_dt(h0[kk], h1[kk], h2[kk], h3[kk], t) / dt)


@njit(**_NO_NRT)
def jacobian_point_kernel(TH, ROFF, PT, STEP, M0, FLAGS, PRM, WS, OUT):
    """:func:`jacobian_kernel` of one candidate TH (1, 3) on the δ_sw channel only (ML objective,
    no per-sample output): OUT (10,) = NE[0, 0], bit for bit; OUT[0] is also SSE[0, 0].

    The inputs that do not change between calls are few arrays prepared once per objective:
    ROFF, PT, STEP as there, M0 (N,) the δ_sw cost weights, FLAGS the per-block flags of
    :func:`point_block_flags`, PRM = (dt, dtau, blend, form) (``P_*``) and the workspace WS
    (``N_POINT_WS``, ≥ :func:`point_workspace_width`), so the call unboxes nine arguments
    instead of twenty-one and allocates nothing.
    """
    dt = PRM[P_DT]
    dtau = PRM[P_DTAU]
    blend = PRM[P_BLEND]
    form = int(PRM[P_FORM])
    Tp = TH[0, 0]
    Th = TH[0, 1]
    td = TH[0, 2]
    alpha = math.exp(-dt / Th)
    oma = 1.0 - alpha
    dal = alpha * dt / (Th * Th)  # dα/dT_h
    d = td / dt
    W = int(math.ceil(d)) + 4
    wl = W + BLOCK
    h = WS[0, :wl]
    hp = WS[1, :wl]
    hq = WS[2, :wl]
    U = WS[3, :BLOCK]
    D = WS[4, :BLOCK]
    DP = WS[5, :BLOCK]
    DQ = WS[6, :BLOCK]
    DT = WS[7, :BLOCK]
    n0 = 0.0
    n1 = 0.0
    n2 = 0.0
    n3 = 0.0
    n4 = 0.0
    n5 = 0.0
    n6 = 0.0
    n7 = 0.0
    n8 = 0.0
    n9 = 0.0
    blk = 0
    for j in range(ROFF.shape[0] - 1):
        a = ROFF[j]
        n = ROFF[j + 1] - a
        m = delay_shift(d, n)
        mi = math.ceil(d)
        if m == 0 and mi == d and mi >= 1:
            m = -mi
        ysp = np.nan
        yspp = np.nan
        for kk in range(wl):
            h[kk] = 0.0
            hp[kk] = 0.0
            hq[kk] = 0.0
        x = 0.0
        xp = 0.0
        xh = 0.0
        xt = 0.0
        for k0 in range(0, n, BLOCK):
            nb = min(BLOCK, n - k0)
            i0 = a + k0
            flags = FLAGS[blk]
            blk += 1
            ysp, yspp = _commands_tangent_point(PT, STEP, i0, nb, form, Tp, Th, td, blend,
                                                dtau, dt, h[W:W + nb], hp[W:W + nb],
                                                hq[W:W + nb], ysp, yspp,
                                                (flags & F_UNIFORM) != 0)
            _delayed_tangent_point(h, hp, hq, W, k0, nb, d, m, oma, dt, U, D, DP, DQ, DT)
            for kk in range(W):
                h[kk] = h[nb + kk]
                hp[kk] = hp[nb + kk]
                hq[kk] = hq[nb + kk]
            DSW = STEP[S_DSW, i0:i0 + nb]
            W0 = M0[i0:i0 + nb]
            if flags & F_UNIT:
                # every weight is 1.0: w·v = v exactly (also for ±0, ±inf, NaN), so the
                # products by the weight are left out; j_i = −x_i enters through exact sign
                # identities: r·(−a) = −(r·a), (−a)(−b) = a·b, n + (−v) = n − v
                for kk in range(nb):
                    xo = x
                    x = alpha * x + U[kk]
                    xp = alpha * xp + DP[kk]
                    xh = alpha * xh + DQ[kk] + dal * (xo - D[kk])
                    xt = alpha * xt + DT[kk]
                    r = DSW[kk] - x
                    n0 += r * r
                    n1 -= r * xp
                    n2 -= r * xh
                    n3 -= r * xt
                    n4 += xp * xp
                    n5 += xp * xh
                    n6 += xp * xt
                    n7 += xh * xh
                    n8 += xh * xt
                    n9 += xt * xt
                continue
            for kk in range(nb):
                xo = x
                x = alpha * x + U[kk]
                xp = alpha * xp + DP[kk]
                xh = alpha * xh + DQ[kk] + dal * (xo - D[kk])
                xt = alpha * xt + DT[kk]
                r = DSW[kk] - x
                w0 = W0[kk]
                j0 = -xp
                j1 = -xh
                j2 = -xt
                n0 += w0 * (r * r)
                n1 += w0 * (r * j0)
                n2 += w0 * (r * j1)
                n3 += w0 * (r * j2)
                n4 += w0 * (j0 * j0)
                n5 += w0 * (j0 * j1)
                n6 += w0 * (j0 * j2)
                n7 += w0 * (j1 * j1)
                n8 += w0 * (j1 * j2)
                n9 += w0 * (j2 * j2)
    OUT[0] = n0
    OUT[1] = n1
    OUT[2] = n2
    OUT[3] = n3
    OUT[4] = n4
    OUT[5] = n5
    OUT[6] = n6
    OUT[7] = n7
    OUT[8] = n8
    OUT[9] = n9
