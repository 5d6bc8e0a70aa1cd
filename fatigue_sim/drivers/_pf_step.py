"""Numba kernel of the preview-follower acting from observations (DESIGN.md §3.3 steps 2-5).

It calls the functions of :mod:`fatigue_sim._kernels` exactly as ``closed_loop_kernel`` does:
``profile_fp`` on the observed preview profile (the same Catmull-Rom arithmetic as
``preview_fp``), ``driver_command`` (``driver_vehicle_coeffs`` + ``neural_command`` /
``correction_command``) with the driver's own vehicle model, ``delayed_command`` over the command
history and the exact lag, then adds the disturbance.
"""

from __future__ import annotations

import math

from numba import njit

from .. import _kernels as K

K.drop_stale_cache(__file__, K.__file__)

_JIT = {"cache": True, "nogil": True}


@njit(**_JIT)
def pf_act(OBS, DP, PV, dtau, dt, HIST, KK, DELTA, YSTAR, Z, OUT_DSW, OUT_CMD, OUT_NOISE):
    """One decision per row b: OBS[b] = (y, ẏ, ÿ, ψ_e, r, u, δ_prev, P_0..P_M).

    DP[b]: packed driver parameters; PV[b]: the driver's vehicle model; HIST[b, :]: command
    history (c_j for j < KK[b]); DELTA[b]: lag state; YSTAR[b]: the correction form's previous
    ÿ* (NaN at the start); Z[b]: this step's standard normal. Writes the applied steering, the
    steering before the disturbance and the disturbance [rad]; advances KK.
    """
    for b in range(OBS.shape[0]):
        obs = OBS[b]
        dp = DP[b]
        y = obs[0]
        ydot = obs[1]
        yddot = obs[2]
        u = obs[5]
        P = obs[7:]
        fp = K.profile_fp(P, dp[K.DRV_TP], dtau)
        ck, ys = K.driver_command(dp, PV[b], fp, y, ydot, yddot, u, YSTAR[b], dt)
        YSTAR[b] = ys
        k = KK[b]
        h = HIST[b]
        h[k] = ck
        alpha = math.exp(-dt / dp[K.DRV_TH])
        d = dp[K.DRV_TD] / dt
        delta = alpha * DELTA[b] + (1.0 - alpha) * K.delayed_command(h, k, d)
        DELTA[b] = delta
        noise = dp[K.DRV_NOISE] * Z[b]
        OUT_CMD[b] = delta
        OUT_NOISE[b] = noise
        OUT_DSW[b] = delta + noise
        KK[b] = k + 1
