"""Numba kernels of the preview-follower acting from observations (DESIGN.md §3.3 steps 2-5).

They call the functions of :mod:`fatigue_sim._kernels` exactly as ``closed_loop_kernel`` does:
the Catmull-Rom of ``profile_fp`` on the observed preview profile (the arithmetic of
``preview_fp``), then ``driver_step`` (command with the driver's own vehicle model, delay over
the command history, exact lag, disturbance) with the lag factors of ``driver_lag``.

The observation may be float32 (the envs' default) or float64: each entry the driver uses is
converted to float64 when it is read (exactly), so the numbers are those of a float64 copy of
the observation, without making one.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import _kernels as K
from .protocol import OBS_PREVIEW, OBS_SPEED, OBS_Y, OBS_YDDOT, OBS_YDOT

K.drop_stale_cache(__file__, K.__file__)

# allocates nothing: compiled without numba's runtime, it keeps no reference counts on the rows
# it hands to the inlined helpers (see fatigue_sim._kernels._NO_NRT)
_JIT = {"cache": True, "nogil": True, "_nrt": False}
_INLINE = {"cache": True, "nogil": True, "inline": "always"}


@njit(**_INLINE)
def obs_fp(obs, Tp, dtau):
    """f_p [m] from an observation row: ``_kernels.profile_fp(obs[7:], Tp, dtau)`` on the
    preview entries converted to float64 (the same operations, so the same bits as on a
    float64 copy of the row)."""
    q = Tp / dtau
    j = int(q)
    t = q - j
    o = OBS_PREVIEW + j
    return K.catmull_rom(np.float64(obs[o - 1]), np.float64(obs[o]), np.float64(obs[o + 1]),
                         np.float64(obs[o + 2]), t)


@njit(**_JIT)
def first_nonfinite_row(OBS):
    """Index of the first row of OBS (2-D) with a NaN or infinite entry, or -1 if none."""
    for b in range(OBS.shape[0]):
        bad = False
        for j in range(OBS.shape[1]):
            bad |= not math.isfinite(OBS[b, j])
        if bad:
            return b
    return -1


N_CACHE = 7
"""Columns of the per-row key of the cached speed-dependent terms: u, T_p, T_h, t_d, form,
blend, u_min (NaN: nothing cached)."""
N_TERMS = 6
"""Columns of the cached terms: G_ay, w4, gain, T_c (``driver_terms``), α, d (``driver_lag``)."""


@njit(**_JIT)
def pf_act(OBS, DP, PV, dtau, dt, HIST, KK, DELTA, YSTAR, ZBUF, ZPOS, draw, KEY, TERMS,
           OUT_DSW, OUT_CMD, OUT_NOISE):
    """One decision per row b: OBS[b] = (y, ẏ, ÿ, ψ_e, r, u, δ_prev, P_0..P_M), float32/64.

    DP[b]: packed driver parameters; PV[b]: the driver's vehicle model; HIST[b, :]: command
    history (c_j for j < KK[b]); DELTA[b]: lag state; YSTAR[b]: the correction form's previous
    ÿ* (NaN at the start). With ``draw`` the step's standard normal of row b is
    ZBUF[b, ZPOS[b]] (ZPOS advances; the caller refills rows at the end of their block),
    else 0. The speed-dependent terms (``driver_terms``, ``driver_lag``) are kept in TERMS[b]
    while the observed speed and the driver's parameters stay those in KEY[b] (the caller sets
    KEY[b, 0] to NaN when PV[b] or dt changes): the same functions as ``driver_step``
    (``command_from_terms`` then ``delay_lag_noise``, as ``closed_loop_kernel``), so the same
    bits. Writes the applied steering, the steering before the disturbance and the
    disturbance [rad]; advances KK.
    """
    for b in range(OBS.shape[0]):
        obs = OBS[b]
        dp = DP[b]
        y = np.float64(obs[OBS_Y])
        ydot = np.float64(obs[OBS_YDOT])
        yddot = np.float64(obs[OBS_YDDOT])
        u = np.float64(obs[OBS_SPEED])
        fp = obs_fp(obs, dp[K.DRV_TP], dtau)
        z = 0.0
        if draw:
            z = ZBUF[b, ZPOS[b]]
            ZPOS[b] += 1
        key = KEY[b]
        tt = TERMS[b]
        if not (key[0] == u and key[1] == dp[K.DRV_TP] and key[2] == dp[K.DRV_TH]
                and key[3] == dp[K.DRV_TD] and key[4] == dp[K.DRV_FORM]
                and key[5] == dp[K.DRV_BLEND] and key[6] == dp[K.DRV_UMIN]):
            G, w4, gain, Tc = K.driver_terms(dp, PV[b], u)
            alpha, d = K.driver_lag(dp, dt)
            tt[0] = G
            tt[1] = w4
            tt[2] = gain
            tt[3] = Tc
            tt[4] = alpha
            tt[5] = d
            key[0] = u
            key[1] = dp[K.DRV_TP]
            key[2] = dp[K.DRV_TH]
            key[3] = dp[K.DRV_TD]
            key[4] = dp[K.DRV_FORM]
            key[5] = dp[K.DRV_BLEND]
            key[6] = dp[K.DRV_UMIN]
        k = KK[b]
        ck, ys = K.command_from_terms(dp, tt[0], tt[1], tt[2], tt[3], fp, y, ydot, yddot,
                                      YSTAR[b], dt)
        dsw, delta, noise = K.delay_lag_noise(dp, ck, HIST[b], k, DELTA[b], tt[4], tt[5], z)
        YSTAR[b] = ys
        DELTA[b] = delta
        OUT_CMD[b] = delta
        OUT_NOISE[b] = noise
        OUT_DSW[b] = dsw
        KK[b] = k + 1
