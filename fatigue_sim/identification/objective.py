"""The identification objective: open-loop replay of the driver on measured signals (DESIGN.md §4).

For a candidate θ = (T_p, T_h, t_d) the replay runs steps 1–4 of DESIGN.md §3.3 on a record's
*measured* y, ẏ, ÿ and preview profile from the first sample with zero initial conditions, giving
δ̂_sw; the residual is r = δ_sw − δ̂_sw. At the true θ of linear-car data r equals the recorded
steering disturbance to rounding. Two objectives use the same replay:

``"ml"`` (default)
    NSSE_δ = Σ_k r_k² / Σ_k (δ_sw,k − mean δ_sw)²: the δ_sw channel alone, normalised. It is a
    monotone function of the Gaussian likelihood under white steering noise (σ² profiled out:
    −2 log L = n log(RSS/n) + const), so its minimiser is the maximum-likelihood estimate.
``"paper"``
    The paper's J_E (eq. 5) with squared, normalised channels,
    J_E = Σ_i w_i Σ_k (z_i,k − ẑ_i,k)² / Σ_k (z_i,k − z̄_i)², z = (δ_sw, ÿ, y), w = (0.8, 0.1, 0.1).
    The vehicle channels' errors ÿ − ÿ̂ and y − ŷ are the linear car's response to the steering
    residual r (exact discretisation of the error dynamics in (y, ψ, v, r), time-varying with the
    speed), restarted at zero every ``restart`` seconds so that integrated noise does not
    dominate.

Both skip the first ``warmup`` seconds of each record, samples with u < ``min_speed`` and the
frozen tail of a diverged record; ``sections`` restricts the cost (not the replay) to one
section kind, skipping ``section_skip`` seconds after each section boundary; ``holdout`` keeps the
last fraction of each record's cost samples out of the estimate for validation. Several records
are pooled: each channel's sums run over all records (deviations from each record's own mean).

The whole population is evaluated in one call to a parallel numba kernel
(:mod:`fatigue_sim.identification._replay`).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numba
import numpy as np

from .._validate import check_choice, check_scalar
from ..drivers import DRIVER_MIN_SPEED, FORMS
from ..linear import lateral_accel_row, state_matrix
from ..preview import preview_profile
from ..record import Record
from ..road import SECTION_KINDS, Road
from ..vehicle import VehicleParams
from . import _replay
from .records import as_records

OBJECTIVES: tuple[str, ...] = ("ml", "paper")
PARAM_NAMES: tuple[str, ...] = ("Tp", "Th", "td")
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "Tp": (0.4, 2.5), "Th": (0.02, 0.35), "td": (0.05, 0.70)}
"""Default search box [s] (DESIGN.md §4)."""
CHANNELS: tuple[str, ...] = ("delta_sw", "yddot", "y")
SERIAL_MAX = 4  # populations up to this size run on one thread (no thread start-up per call)
_IU = np.array([[4, 5, 6], [5, 7, 8], [6, 8, 9]])  # JᵀJ's entries in the normal-equation rows


@dataclass(frozen=True)
class ObjectiveConfig:
    """Settings of the identification objective (DESIGN.md §4; every default documented).

    Parameters
    ----------
    kind : {"ml", "paper"}
        ``"ml"``: normalised δ_sw-channel sum of squares (maximum likelihood). ``"paper"``: J_E.
    weights : (w_δ, w_ÿ, w_y)
        Channel weights of J_E (paper: 0.8, 0.1, 0.1), each ≥ 0, not all zero.
    warmup : float
        Seconds skipped at the start of each record [s] (default 2).
    min_speed : float
        Samples with u below it are skipped [m/s] (default 8, the driver model's floor).
    restart : float or None
        Period of the vehicle-channel restart [s] (default 2); ``None``: never restart.
    sections : {"gentle", "large_curvature"} or None
        Restrict the cost to one section kind (the replay still runs over the whole record).
    section_skip : float
        Seconds skipped after each section boundary when ``sections`` is set [s] (default 2).
    holdout : float
        Fraction of each record's cost samples, at its end, held out for validation (default 0).
    """

    kind: str = "ml"
    weights: tuple[float, float, float] = (0.8, 0.1, 0.1)
    warmup: float = 2.0
    min_speed: float = 8.0
    restart: float | None = 2.0
    sections: str | None = None
    section_skip: float = 2.0
    holdout: float = 0.0

    def __post_init__(self) -> None:
        check_choice("objective", self.kind, OBJECTIVES)
        w = tuple(float(check_scalar(f"weights[{i}]", x, 0.0, 1e6))
                  for i, x in enumerate(self.weights))
        if len(w) != 3 or sum(w) <= 0:
            raise ValueError(f"weights must be three non-negative numbers, not all zero, got "
                             f"{self.weights!r}")
        object.__setattr__(self, "weights", w)
        check_scalar("warmup", self.warmup, 0.0, 1e4, unit="s")
        check_scalar("min_speed", self.min_speed, 0.0, 100.0, unit="m/s")
        if self.restart is not None:
            check_scalar("restart", self.restart, 0.0, 1e5, lo_open=True, unit="s")
        if self.sections is not None:
            check_choice("sections", self.sections, SECTION_KINDS)
        check_scalar("section_skip", self.section_skip, 0.0, 1e4, unit="s")
        check_scalar("holdout", self.holdout, 0.0, 0.9)


@dataclass(frozen=True)
class _Prepared:
    """θ-independent arrays of the pooled records (record j: rows ROFF[j]:ROFF[j+1])."""

    ROFF: np.ndarray
    PT: np.ndarray  # (M+1, N): preview profile transposed
    Y: np.ndarray
    YD: np.ndarray
    YDD: np.ndarray
    DSW: np.ndarray
    U: np.ndarray
    G: np.ndarray
    T1: np.ndarray
    TY1: np.ndarray
    STEP: np.ndarray  # (7, N): the kernel's per-step inputs (rows _replay.S_*)
    est: np.ndarray  # bool (N,)
    val: np.ndarray  # bool (N,)
    vehicles: tuple[VehicleParams, ...]
    extra: dict[str, Any] = field(default_factory=dict)


def _channel_norms(z: tuple[np.ndarray, ...], mask: np.ndarray, roff: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    for c, arr in enumerate(z):
        for j in range(len(roff) - 1):
            seg = arr[roff[j]:roff[j + 1]][mask[roff[j]:roff[j + 1]]]
            if seg.size:
                out[c] += float(np.sum((seg - seg.mean()) ** 2))
    return out


def expm_batch(M: np.ndarray) -> np.ndarray:
    """exp of a stack of small matrices (..., n, n): scaling and squaring with a Taylor series.

    Vectorised over the stack (``scipy.linalg.expm`` loops over it in Python, ~1 ms a matrix).
    The scaled matrices have 1-norm ≤ 1/2 and the series runs to 18 terms, so the truncation
    error is below 1e-18 relative; checked against ``scipy.linalg.expm`` in the tests.
    """
    M = np.asarray(M, dtype=float)
    nrm = np.max(np.sum(np.abs(M), axis=-2), axis=-1)
    s = np.maximum(0, np.ceil(np.log2(np.maximum(nrm, 1e-300) / 0.5))).astype(int)
    smax = int(s.max()) if s.size else 0
    A = M / (2.0 ** s)[..., None, None]
    eye = np.broadcast_to(np.eye(M.shape[-1]), M.shape)
    E = eye.copy()
    term = eye.copy()
    for k in range(1, 19):
        term = term @ A / k
        E = E + term
    for j in range(smax):
        sq = s > j
        E = np.where(sq[..., None, None], E @ E, E)
    return E


def vehicle_error_maps(vehicle: VehicleParams, u: np.ndarray, dt: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact one-step maps of the vehicle-channel error state e = (y, ψ, v, r), per step.

    The residual r_k is held on [t_k, t_k+1) and the speed is taken at mid-step,
    (u_k + u_{k+1})/2, as the simulator does. Returns (PHI (N, 4, 4), GAM (N, 4), CAY (N, 4),
    DAY (N,)) with e_{k+1} = PHI_k e_k + GAM_k r_k and the a_y error at t_k
    CAY_k·e_k + DAY_k r_{k−1} (ÿ is sensed with the previous steering held), linearised about the
    centreline (small heading error).
    """
    u = np.asarray(u, dtype=float)
    n = u.shape[0]
    um = np.empty(n)
    um[:-1] = 0.5 * (u[:-1] + u[1:])
    um[-1] = u[-1]
    m, Iz, a, b, k1, k2, i = vehicle.packed()
    a11, a12, a21, a22, b1, b2 = state_matrix(m, Iz, a, b, k1, k2, i, um)
    Mx = np.zeros((n, 5, 5))
    Mx[:, 0, 1] = um
    Mx[:, 0, 2] = 1.0
    Mx[:, 1, 3] = 1.0
    Mx[:, 2, 2] = a11
    Mx[:, 2, 3] = a12
    Mx[:, 3, 2] = a21
    Mx[:, 3, 3] = a22
    Mx[:, 2, 4] = b1
    Mx[:, 3, 4] = b2
    E = expm_batch(Mx * dt)
    PHI = np.ascontiguousarray(E[:, :4, :4])
    GAM = np.ascontiguousarray(E[:, :4, 4])
    cv, cr, cd = lateral_accel_row(m, a, b, k1, k2, i, u)
    CAY = np.zeros((n, 4))
    CAY[:, 2] = cv
    CAY[:, 3] = cr
    DAY = np.full(n, cd)
    return PHI, GAM, CAY, DAY


class ReplayObjective:
    """Open-loop replay cost of driver parameters on one or several pooled records.

    Parameters
    ----------
    records : record, Trajectory, or a list of them
        See :mod:`fatigue_sim.identification.records`.
    road : Road or list of Road, optional
        The road of each record (default: the record's own).
    vehicle : VehicleParams or list, optional
        The car (the default car if omitted): the driver's internal model and the vehicle
        channels of ``"paper"``.
    config : ObjectiveConfig, optional
    form : {"neural", "correction"}
        Driver-model form replayed (DESIGN.md §3.3; default the paper's eq. 3 neural form).
    blend : float
        The "a" of the correction form.
    driver_u_min : float
        Speed below which the driver's coefficients are clamped [m/s] (default 8).
    driver_vehicle : VehicleParams, optional
        The driver's internal vehicle model if it differs from ``vehicle``.

    Notes
    -----
    Calling the objective with X of shape (P, 3) returns P costs (one parallel kernel call);
    with shape (3,) a float. Points outside the model's domain (T_p off the preview grid,
    t_d < 2 dt, T_h ≤ 0) raise ValueError.
    """

    def __init__(self, records: Any, road: Road | Sequence[Road] | None = None,
                 vehicle: VehicleParams | Sequence[VehicleParams] | None = None, *,
                 config: ObjectiveConfig | None = None, form: str = "neural",
                 blend: float = 1.0, driver_u_min: float = DRIVER_MIN_SPEED,
                 driver_vehicle: VehicleParams | None = None) -> None:
        self.config = config or ObjectiveConfig()
        if not isinstance(self.config, ObjectiveConfig):
            raise ValueError("config must be an ObjectiveConfig")
        self.records: list[Record] = as_records(records, road)
        self.form = check_choice("form", form, FORMS)
        self.blend = check_scalar("blend", blend, 0.0, 1.0)
        self.driver_u_min = check_scalar("driver_u_min", driver_u_min, 1.0, 40.0, unit="m/s")
        nrec = len(self.records)
        if vehicle is None:
            vehicles = [VehicleParams()] * nrec
        elif isinstance(vehicle, list | tuple):
            if len(vehicle) != nrec:
                raise ValueError(f"vehicle must be one VehicleParams or one per record ({nrec})")
            vehicles = list(vehicle)
        else:
            vehicles = [vehicle] * nrec
        for v in vehicles:
            if not isinstance(v, VehicleParams):
                raise ValueError(f"vehicle must be VehicleParams, got {type(v).__name__}")
        if driver_vehicle is not None and not isinstance(driver_vehicle, VehicleParams):
            raise ValueError("driver_vehicle must be VehicleParams")
        self.vehicles = tuple(vehicles)
        self.driver_vehicle = driver_vehicle
        self.dt = float(self.records[0].dt)
        self.preview = self.records[0].preview
        self._prep = self._prepare()
        self.norm_est = _channel_norms(self._z, self._prep.est, self._prep.ROFF)
        self.norm_val = _channel_norms(self._z, self._prep.val, self._prep.ROFF)
        self.n_est = int(self._prep.est.sum())
        self.n_val = int(self._prep.val.sum())
        if self.n_est < 10:
            raise ValueError(f"the cost window holds {self.n_est} samples: the records are too "
                             f"short for warmup = {self.config.warmup:g} s, min_speed = "
                             f"{self.config.min_speed:g} m/s, sections = "
                             f"{self.config.sections!r}")
        used = [c for c, w in enumerate(self.weights) if w > 0]
        for c in used:
            if not self.norm_est[c] > 0:
                raise ValueError(f"channel {CHANNELS[c]!r} does not vary in the cost window: "
                                 f"its normalised error is undefined")
        self._mask_est = np.ascontiguousarray(np.broadcast_to(
            self._prep.est.astype(float), (3, self._prep.est.size)))
        self._mask_val = np.ascontiguousarray(np.broadcast_to(
            self._prep.val.astype(float), (3, self._prep.val.size)))
        self._dummy2 = np.zeros((1, 1))
        self._dummy3 = np.zeros((1, 4, 4))
        self._dummy4 = np.zeros((1, 1, 1, 1))
        self._groups = np.array([0, self.n_records], dtype=np.int64)
        self._form_code = FORMS.index(self.form)
        self._memo: tuple[np.ndarray, np.ndarray] | None = None
        self._serial_items: dict[int, np.ndarray] = {}
        self._weight_array = np.asarray(self.weights, dtype=float)
        self._ne_calls: dict[int, tuple[Any, ...]] = {}  # normal_equations_point's kernel calls
        self._dom_lo = self.domain[:, 0] - 1e-12
        self._dom_hi = self.domain[:, 1] + 1e-12
        self.n_replayed = 0  # population rows actually replayed by __call__ (the rest repeated)

    # ---- set-up ---------------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        return self.config.kind

    @property
    def weights(self) -> tuple[float, float, float]:
        """Channel weights of the cost: (1, 0, 0) for ``"ml"``, the configured ones for J_E."""
        return (1.0, 0.0, 0.0) if self.kind == "ml" else self.config.weights

    @property
    def n_records(self) -> int:
        return len(self.records)

    @property
    def n_steps(self) -> int:
        return int(self._prep.Y.shape[0])

    @property
    def domain(self) -> np.ndarray:
        """Largest box (3, 2) on which the replay is defined."""
        lo, hi = self.preview.tp_range
        return np.array([[lo, hi], [1e-3, 10.0], [2.0 * self.dt, 5.0]])

    def _prepare(self) -> _Prepared:
        cfg = self.config
        recs = self.records
        lens = [r.n_steps for r in recs]
        roff = np.concatenate(([0], np.cumsum(lens))).astype(np.int64)
        cat = {f: np.ascontiguousarray(np.concatenate([getattr(r, f) for r in recs]))
               for f in ("y", "ydot", "yddot", "delta_sw", "u")}
        PT = np.ascontiguousarray(np.concatenate([
            preview_profile(r.road, r.s, r.u, r.preview) for r in recs]).T)
        N = roff[-1]
        G = np.empty(N)
        T1 = np.empty(N)
        TY1 = np.empty(N)
        est = np.zeros(N, dtype=bool)
        val = np.zeros(N, dtype=bool)
        form_code = FORMS.index(self.form)
        for j, (r, veh) in enumerate(zip(recs, self.vehicles)):
            a, b = roff[j], roff[j + 1]
            pv = (self.driver_vehicle or veh).packed()
            dp = np.array([0.0, 0.0, 0.0, 0.0, float(form_code), self.blend, self.driver_u_min])
            g, t1, ty1 = np.empty(b - a), np.empty(b - a), np.empty(b - a)
            _replay.driver_coeffs_many(dp, pv, np.ascontiguousarray(r.u), g, t1, ty1)
            G[a:b], T1[a:b], TY1[a:b] = g, t1, ty1
            veh.check_speed(float(r.u.max()), name=f"record {j} speed")
            m = self._record_mask(r)
            idx = np.flatnonzero(m)
            nh = int(math.ceil(cfg.holdout * idx.size)) if cfg.holdout > 0 else 0
            v = np.zeros_like(m)
            if nh:
                v[idx[idx.size - nh:]] = True
                m[idx[idx.size - nh:]] = False
            est[a:b], val[a:b] = m, v
        STEP = np.empty((_replay.N_STEP_ROWS, N))
        for row, arr in ((_replay.S_Y, cat["y"]), (_replay.S_YD, cat["ydot"]),
                         (_replay.S_YDD, cat["yddot"]), (_replay.S_G, G), (_replay.S_T1, T1),
                         (_replay.S_TY1, TY1), (_replay.S_DSW, cat["delta_sw"])):
            STEP[row] = arr
        return _Prepared(ROFF=roff, PT=PT, Y=cat["y"], YD=cat["ydot"], YDD=cat["yddot"],
                         DSW=cat["delta_sw"], U=cat["u"], G=G, T1=T1, TY1=TY1, STEP=STEP,
                         est=est, val=val, vehicles=self.vehicles)

    def _record_mask(self, r: Record) -> np.ndarray:
        cfg = self.config
        trel = r.t - r.t[0]
        m = (trel >= cfg.warmup - 1e-9 * max(1.0, cfg.warmup)) & (r.u >= cfg.min_speed)
        if r.diverged_at is not None and r.diverged_at >= 0:
            m[int(r.diverged_at):] = False
        if cfg.sections is not None:
            code = SECTION_KINDS.index(cfg.sections)
            sec = np.asarray(r.section)
            change = np.flatnonzero(np.diff(sec.astype(np.int64)) != 0) + 1
            last = np.full(r.n_steps, r.t[0])
            if change.size:
                idx = np.searchsorted(change, np.arange(r.n_steps), side="right") - 1
                ok = idx >= 0
                last[ok] = r.t[change[idx[ok]]]
            since = r.t - last
            first_ok = since >= cfg.section_skip - 1e-9
            first_ok[: (change[0] if change.size else r.n_steps)] = True  # before any boundary
            m &= (sec == code) & first_ok
        return m

    @cached_property
    def _z(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (self._prep.DSW, self._prep.YDD, self._prep.Y)

    @cached_property
    def _vehicle_maps(self) -> tuple[np.ndarray, ...]:
        """Vehicle-channel error maps and restart flags of all records (computed on first use)."""
        parts: list[tuple[np.ndarray, ...]] = []
        restart = np.zeros(self.n_steps, dtype=np.int8)
        roff = self._prep.ROFF
        nr = None if self.config.restart is None else max(
            1, int(round(self.config.restart / self.dt)))
        for j, (r, veh) in enumerate(zip(self.records, self.vehicles)):
            parts.append(vehicle_error_maps(veh, r.u, self.dt))
            k = np.arange(r.n_steps)
            restart[roff[j]:roff[j + 1]] = (k == 0) if nr is None else (k % nr == 0)
        PHI, GAM, CAY, DAY = (np.ascontiguousarray(np.concatenate([p[i] for p in parts]))
                              for i in range(4))
        return PHI, GAM, CAY, DAY, restart

    # ---- evaluation ----------------------------------------------------------------------------
    def check_points(self, X: Any) -> np.ndarray:
        """X as a C-contiguous (P, 3) float array inside :attr:`domain`, else ValueError."""
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"parameters must have shape (3,) or (P, 3) for (Tp, Th, td), got "
                             f"{X.shape}")
        # one vectorised test (NaN fails it) on the hot path; the loop only names the culprit
        if (X >= self._dom_lo).all() and (X <= self._dom_hi).all():
            return X if X.flags.c_contiguous else np.ascontiguousarray(X)
        if not np.all(np.isfinite(X)):
            raise ValueError("parameters must be finite")
        dom = self.domain
        for c, name in enumerate(PARAM_NAMES):
            lo, hi = dom[c]
            bad = (X[:, c] < lo - 1e-12) | (X[:, c] > hi + 1e-12)
            if bad.any():
                raise ValueError(f"{name} must be in [{lo:g}, {hi:g}] s (the replay's domain), "
                                 f"got {X[bad, c][0]:g}")
        return np.ascontiguousarray(X)

    def _kernel_inputs(self, paper: bool) -> tuple[Any, ...]:
        """(RESTART, PHI, GAM, CAY, DAY) of the kernels: the vehicle maps, or dummies."""
        return self._paper_inputs if paper else self._ml_inputs

    @cached_property
    def _paper_inputs(self) -> tuple[Any, ...]:
        PHI, GAM, CAY, DAY, RESTART = self._vehicle_maps
        return RESTART, PHI, GAM, CAY, DAY

    @cached_property
    def _ml_inputs(self) -> tuple[Any, ...]:
        return np.zeros(1, dtype=np.int8), self._dummy3, self._dummy2, self._dummy2, np.zeros(1)

    def _items(self, npop: int, parallel: bool) -> np.ndarray:
        """Work items (group, p0, p1) of the kernels: one per thread when parallel."""
        if not parallel:
            items = self._serial_items.get(npop)
            if items is None:  # one per population size: the arrays are read-only inputs
                items = self._serial_items[npop] = np.array([[0, 0, npop]], dtype=np.int64)
            return items
        nt = max(1, numba.get_num_threads())
        size = max(4, -(-npop // nt))
        starts = np.arange(0, npop, size)
        return np.column_stack([np.zeros_like(starts), starts,
                                np.minimum(starts + size, npop)]).astype(np.int64)

    def _run(self, X: np.ndarray, *, mask: np.ndarray, paper: bool, want_res: bool
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        pr = self._prep
        npop = X.shape[0]
        if want_res:
            RT = np.empty((self.n_steps, npop))
            EAYT = np.zeros((self.n_steps, npop)) if paper else self._dummy2
            EYT = np.zeros((self.n_steps, npop)) if paper else self._dummy2
        else:
            RT = EAYT = EYT = self._dummy2
        SSE = np.empty((npop, 3))
        parallel = npop > SERIAL_MAX and numba.get_num_threads() > 1
        kernel = _replay.replay_kernel if parallel else _replay.replay_kernel_serial
        kernel(self._items(npop, parallel), self._groups, X, pr.ROFF, pr.PT, pr.STEP, self.dt,
               self.preview.dtau, self._form_code, self.blend, mask, bool(paper),
               *self._kernel_inputs(paper), bool(want_res), RT, EAYT, EYT, SSE)
        # the kernel stores the errors sample-major; (P, N) views for the callers
        return SSE, RT.T, EAYT.T, EYT.T

    def _run_jacobian(self, X: np.ndarray, *, paper: bool, want_res: bool
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(SSE (P, 3), normal equations (P, 3, 10), per-sample errors and gradients
        (N, P, 3, 4) or a dummy) on the estimation samples; see ``_replay.jacobian_kernel``."""
        npop = X.shape[0]
        RJ = np.zeros((self.n_steps, npop, 3, 4)) if want_res else self._dummy4
        NE = np.empty((npop, 3, 10))
        SSE = np.empty((npop, 3))
        parallel = npop > SERIAL_MAX and numba.get_num_threads() > 1
        kernel = _replay.jacobian_kernel if parallel else _replay.jacobian_kernel_serial
        kernel(*self._jacobian_args(X, NE, SSE, RJ, paper=paper, want_res=want_res,
                                    parallel=parallel))
        return SSE, NE, RJ

    def _jacobian_args(self, X: np.ndarray, NE: np.ndarray, SSE: np.ndarray, RJ: np.ndarray, *,
                       paper: bool, want_res: bool, parallel: bool) -> tuple[Any, ...]:
        """The arguments of ``_replay.jacobian_kernel`` for X and its output buffers."""
        pr = self._prep
        RESTART, PHI, GAM, CAY, DAY = self._kernel_inputs(paper)
        return (self._items(X.shape[0], parallel), self._groups, X, pr.ROFF, pr.PT, pr.STEP,
                self.dt, self.preview.dtau, self._form_code, self.blend, self._mask_est,
                bool(paper), RESTART, PHI, GAM, CAY, DAY, bool(want_res), RJ, NE, SSE)

    def sse(self, X: Any, *, which: str = "estimation", paper: bool | None = None
            ) -> np.ndarray:
        """Per-channel sums of squared errors (P, 3) on the estimation or validation samples."""
        X = self.check_points(X)
        mask = self._mask_est if which == "estimation" else self._mask_val
        paper = self.kind == "paper" if paper is None else paper
        return self._run(X, mask=mask, paper=paper, want_res=False)[0]

    def cost_from_sse(self, S: np.ndarray, norms: np.ndarray | None = None) -> np.ndarray:
        norms = self.norm_est if norms is None else norms
        w = self.weights
        out = np.zeros(S.shape[0])
        for c in range(3):
            if w[c] > 0:
                out += w[c] * S[:, c] / norms[c]
        return out

    def __call__(self, X: Any) -> np.ndarray | float:
        """Cost of one point (3,) → float, or of a population (P, 3) → (P,).

        A population's rows that repeat bit for bit (within the call, or from the previous
        call: RCQGA re-evaluates every niche's unchanged best each generation) are replayed
        once; the costs are the same numbers a replay gives.
        """
        if isinstance(X, np.ndarray) and X.ndim == 2 and X.shape[0] > SERIAL_MAX:
            c = self._memo_costs(X)
            if c is not None:
                return c
        single = np.ndim(X) == 1
        X = self.check_points(X)
        if X.shape[0] <= SERIAL_MAX:
            S = self._run(X, mask=self._mask_est, paper=self.kind == "paper", want_res=False)[0]
            c = self.cost_from_sse(S)
            return float(c[0]) if single else c
        return self._memo_costs(X)

    def _memo_costs(self, X: np.ndarray) -> np.ndarray | None:
        """Costs of a population through the memo; None unless X is a C-contiguous float
        (P, 3) array inside :attr:`domain` (the caller then checks it and names the fault)."""
        if X.dtype != np.float64 or X.shape[1] != 3 or not X.flags.c_contiguous:
            return None
        memo = self._memo if self._memo is not None else (np.empty((0, 3), np.int64),
                                                          np.empty(0))
        XB = X.view(np.int64)
        slot, first, cu, todo, inside = _memo_plan(X, XB, self._dom_lo, self._dom_hi, *memo)
        if not inside:
            return None
        if todo.size:
            S = self._run(np.ascontiguousarray(X[first[todo]]), mask=self._mask_est,
                          paper=self.kind == "paper", want_res=False)[0]
            _memo_store(cu, todo, S, self._weight_array, self.norm_est)
        self._memo = (XB[first], cu)
        self.n_replayed += int(todo.size)
        return cu[slot]

    cost = __call__

    @property
    def n_residuals(self) -> int:
        return self.n_est * (1 if self.kind == "ml" else sum(w > 0 for w in self.weights))

    def residuals(self, X: Any) -> np.ndarray:
        """Scaled residual vectors whose sum of squares is the cost: (n_res,) or (P, n_res).

        ``"ml"``: r_k / sqrt(Σ(δ_sw − mean)²) on the estimation samples; ``"paper"``: the three
        channels' errors scaled by sqrt(w_i / Σ(z_i − z̄_i)²), stacked.
        """
        single = np.ndim(X) == 1
        X = self.check_points(X)
        paper = self.kind == "paper"
        _, RES, EAY, EY = self._run(X, mask=self._mask_est, paper=paper, want_res=True)
        idx = self._prep.est
        if not paper:
            out = RES[:, idx] / math.sqrt(self.norm_est[0])
        else:
            blocks = [arr[:, idx] * math.sqrt(w / n) for arr, w, n in
                      zip((RES, EAY, EY), self.weights, self.norm_est) if w > 0]
            out = np.concatenate(blocks, axis=1)
        return out[0] if single else out

    def raw_residuals(self, X: Any) -> np.ndarray:
        """Unscaled δ_sw residuals r = δ_sw − δ̂_sw [rad] on the estimation samples."""
        single = np.ndim(X) == 1
        X = self.check_points(X)
        _, RES, _, _ = self._run(X, mask=self._mask_est, paper=False, want_res=True)
        out = RES[:, self._prep.est]
        return out[0] if single else out

    def jacobian(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`residuals` and their exact θ-derivatives (forward mode, one replay).

        Returns (R, J): R as :meth:`residuals` ((n_res,) or (P, n_res)), J = ∂R/∂(T_p, T_h, t_d)
        of shape (n_res, 3) or (P, n_res, 3).
        """
        single = np.ndim(X) == 1
        X = self.check_points(X)
        paper = self.kind == "paper"
        _, _, RJ = self._run_jacobian(X, paper=paper, want_res=True)
        V = RJ[self._prep.est]  # (n_est, P, 3, 4)
        rs, js = [], []
        for c, (w, nrm) in enumerate(zip(self.weights, self.norm_est)):
            if w <= 0:
                continue
            if not paper:
                s = 1.0 / math.sqrt(nrm)
                rs.append(V[:, :, c, 0].T / math.sqrt(nrm))
            else:
                s = math.sqrt(w / nrm)
                rs.append(V[:, :, c, 0].T * s)
            js.append(V[:, :, c, 1:].transpose(1, 0, 2) * s)
        R = np.concatenate(rs, axis=1)
        J = np.concatenate(js, axis=1)
        return (R[0], J[0]) if single else (R, J)

    def raw_jacobian(self, X: Any) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`raw_residuals` and their exact θ-derivatives: ((P, n_est), (P, n_est, 3))."""
        single = np.ndim(X) == 1
        X = self.check_points(X)
        _, _, RJ = self._run_jacobian(X, paper=False, want_res=True)
        V = RJ[self._prep.est]
        R = np.ascontiguousarray(V[:, :, 0, 0].T)
        J = np.ascontiguousarray(V[:, :, 0, 1:].transpose(1, 0, 2))
        return (R[0], J[0]) if single else (R, J)

    def costs_by_record(self, X: Any) -> np.ndarray:
        """Each record's own cost of its own population, in one kernel call: (R, P).

        X has shape (R, P, 3): row r is a population for record r alone (independent problems,
        e.g. one RCQGA generation per record of a campaign), not pooled. The values are bit for
        bit those of ``ReplayObjective(records[r], ...)`` with the same settings.
        """
        X = np.asarray(X, dtype=float)
        R = self.n_records
        if X.ndim != 3 or X.shape[0] != R or X.shape[2] != 3:
            raise ValueError(f"X must have shape ({R}, P, 3) (one population per record), got "
                             f"{X.shape}")
        P = X.shape[1]
        flat = self.check_points(X.reshape(R * P, 3))
        pr = self._prep
        paper = self.kind == "paper"
        RESTART, PHI, GAM, CAY, DAY = self._kernel_inputs(paper)
        # one thread (a campaign worker): the serial kernel, without a parallel region and
        # without compiling the parallel variant
        parallel = R * P > SERIAL_MAX and numba.get_num_threads() > 1
        nt = max(1, numba.get_num_threads()) if parallel else 1
        size = max(4, -(-P // max(1, nt // R))) if nt > R else P
        items = np.array([[g, g * P + a, g * P + min(a + size, P)]
                          for g in range(R) for a in range(0, P, size)], dtype=np.int64)
        SSE = np.empty((R * P, 3))
        kernel = _replay.replay_kernel if parallel else _replay.replay_kernel_serial
        kernel(items, np.arange(R + 1, dtype=np.int64), flat, pr.ROFF, pr.PT, pr.STEP, self.dt,
               self.preview.dtau, self._form_code, self.blend, self._mask_est, paper, RESTART,
               PHI, GAM, CAY, DAY, False, self._dummy2, self._dummy2, self._dummy2, SSE)
        out = np.empty((R, P))
        for r in range(R):
            out[r] = self.cost_from_sse(SSE[r * P:(r + 1) * P], self._norms_by_record[r])
        return out

    @cached_property
    def _norms_by_record(self) -> list[np.ndarray]:
        roff = self._prep.ROFF
        return [_channel_norms(tuple(z[roff[r]:roff[r + 1]] for z in self._z),
                               self._prep.est[roff[r]:roff[r + 1]],
                               np.array([0, roff[r + 1] - roff[r]]))
                for r in range(self.n_records)]

    def gauss_newton(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gauss–Newton terms of :meth:`residuals`: (cost (P,), g (P, 3), A (P, 3, 3)).

        cost is bit for bit :meth:`__call__`'s; g = Jᵀres and A = JᵀJ with the exact Jacobian
        of the scaled residual vector, accumulated in the replay (forward mode).
        """
        X = self.check_points(X)
        paper = self.kind == "paper"
        SSE, NE, _ = self._run_jacobian(X, paper=paper, want_res=False)
        sc = np.array([w / n if w > 0 else 0.0 for w, n in zip(self.weights, self.norm_est)])
        ne = np.einsum("c,pcj->pj", sc, NE)
        return self.cost_from_sse(SSE), ne[:, 1:4], ne[:, _IU]

    def normal_equations(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gauss–Newton terms of the raw δ_sw residuals r on the estimation samples.

        Returns (RSS (P,), g (P, 3), A (P, 3, 3)): RSS = Σ r², g = Jᵀr, A = JᵀJ with
        J = ∂r/∂(T_p, T_h, t_d), accumulated in the replay (no residual vector is stored). RSS is
        bit for bit ``sse(X, paper=False)[:, 0]``.
        """
        X = self.check_points(X)
        SSE, NE, _ = self._run_jacobian(X, paper=False, want_res=False)
        ne = NE[:, 0]
        return SSE[:, 0].copy(), ne[:, 1:4].copy(), ne[:, _IU]

    def normal_equations_point(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """:meth:`normal_equations` of one point x (3,) as (RSS, g (3,), A (3, 3)), the same
        numbers bit for bit, on a lean call path for the many single-point calls of least
        squares and the profile likelihood: the domain check on three scalars and
        ``_replay.jacobian_point_kernel`` (the general kernel's arithmetic for one point and the
        δ_sw channel) with its nine arguments, workspace and output kept between calls (per
        thread).
        """
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        lo, hi = self._dom_lo, self._dom_hi
        if not (lo[0] <= x0 <= hi[0] and lo[1] <= x1 <= hi[1] and lo[2] <= x2 <= hi[2]):
            self.check_points(np.array([x0, x1, x2]))  # raises, naming the parameter
        tid = threading.get_ident()
        call = self._ne_calls.get(tid)  # buffers per thread: concurrent callers never share
        if call is None:
            call = self._ne_calls[tid] = self._jacobian_point_args()
        X, OUT = call[0], call[-1]
        X[0, 0] = x0
        X[0, 1] = x1
        X[0, 2] = x2
        _replay.jacobian_point_kernel(*call)
        return float(OUT[0]), OUT[1:4].copy(), OUT[_IU]

    def _jacobian_point_args(self) -> tuple[Any, ...]:
        """The arguments of ``_replay.jacobian_point_kernel``: (X (1, 3) to fill, ROFF, PT,
        STEP, δ_sw weights, per-block flags, (dt, dtau, blend, form), workspace, output (10,))."""
        pr = self._prep
        m0 = np.ascontiguousarray(self._mask_est[0])
        flags = np.empty(_replay.n_point_blocks(pr.ROFF), dtype=np.int64)
        _replay.point_block_flags(pr.ROFF, pr.STEP, m0, flags)
        prm = np.empty(4)
        prm[_replay.P_DT] = self.dt
        prm[_replay.P_DTAU] = self.preview.dtau
        prm[_replay.P_BLEND] = self.blend
        prm[_replay.P_FORM] = float(self._form_code)
        width = _replay.point_workspace_width(float(self._dom_hi[2]), self.dt)
        return (np.empty((1, 3)), pr.ROFF, pr.PT, pr.STEP, m0, flags, prm,
                np.zeros((_replay.N_POINT_WS, width)), np.empty(10))

    def replay(self, x: Any) -> list[dict[str, np.ndarray]]:
        """The replay at one θ, per record: δ̂_sw, residual r, vehicle-channel errors, masks."""
        X = self.check_points(np.asarray(x, dtype=float).reshape(3))
        _, RES, EAY, EY = self._run(X, mask=self._mask_est, paper=True, want_res=True)
        out = []
        roff = self._prep.ROFF
        for j, r in enumerate(self.records):
            a, b = roff[j], roff[j + 1]
            out.append({"t": r.t, "delta_sw": r.delta_sw, "delta_hat": r.delta_sw - RES[0, a:b],
                        "r": RES[0, a:b].copy(), "e_yddot": EAY[0, a:b].copy(),
                        "e_y": EY[0, a:b].copy(), "estimation": self._prep.est[a:b].copy(),
                        "validation": self._prep.val[a:b].copy()})
        return out

    def fit(self, x: Any, which: str = "estimation") -> dict[str, float] | None:
        """Fit % per channel, 100 (1 − ‖z − ẑ‖/‖z − z̄‖) (MATLAB's NRMSE fit), or None if empty.

        δ_sw: the open-loop replay; ÿ and y: the vehicle channels with the periodic restart.
        """
        check_choice("which", which, ("estimation", "validation"))
        norms = self.norm_est if which == "estimation" else self.norm_val
        if (self.n_est if which == "estimation" else self.n_val) == 0:
            return None
        S = self.sse(x, which=which, paper=True)[0]
        out = {}
        for c, name in enumerate(CHANNELS):
            out[name] = float(100.0 * (1.0 - math.sqrt(S[c] / norms[c]))) if norms[c] > 0 \
                else float("nan")
        return out

    def with_records(self, records: Any = None, road: Road | Sequence[Road] | None = None, *,
                     vehicle: VehicleParams | Sequence[VehicleParams] | None = None,
                     **config_changes: Any) -> ReplayObjective:
        """The same objective (driver model, car, settings) on other records or settings.

        ``records`` default to this objective's; ``vehicle`` defaults to this objective's cars
        (one per record, so give it when the number of records changes); keyword arguments
        change fields of the :class:`ObjectiveConfig` (e.g. ``kind="ml"``, ``holdout=0.0``).
        """
        return ReplayObjective(
            self.records if records is None else records, road,
            list(self.vehicles) if vehicle is None else vehicle,
            config=replace(self.config, **config_changes) if config_changes else self.config,
            form=self.form, blend=self.blend, driver_u_min=self.driver_u_min,
            driver_vehicle=self.driver_vehicle)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: kind, weights, sample counts, dt and the cost window."""
        return {"objective": self.kind, "weights": list(self.weights),
                "n_records": self.n_records, "n_steps": self.n_steps,
                "n_estimation": self.n_est, "n_validation": self.n_val, "dt": self.dt,
                "config": {k: getattr(self.config, k) for k in (
                    "warmup", "min_speed", "restart", "sections", "section_skip", "holdout")}}

    def describe(self) -> str:
        """One line: the objective, its records and its cost window."""
        return (f"objective {self.kind!r} on {self.n_records} record(s) of {self.n_steps} "
                f"steps at dt = {self.dt:g} s: {self.n_est} estimation and {self.n_val} "
                f"validation samples")


def check_bounds(bounds: Any, objective: ReplayObjective | None = None) -> np.ndarray:
    """Bounds as a (3, 2) array from a dict {"Tp": (lo, hi), ...}, a sequence, or None."""
    if bounds is None:
        b = np.array([DEFAULT_BOUNDS[n] for n in PARAM_NAMES], dtype=float)
    elif isinstance(bounds, dict):
        unknown = set(bounds) - set(PARAM_NAMES)
        if unknown:
            raise ValueError(f"bounds keys must be among {PARAM_NAMES}, got {sorted(unknown)}")
        b = np.array([bounds.get(n, DEFAULT_BOUNDS[n]) for n in PARAM_NAMES], dtype=float)
    else:
        try:
            b = np.array(bounds, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("bounds must be a dict or a (3, 2) sequence of (low, high)") from None
    if b.shape != (3, 2) or not np.all(np.isfinite(b)) or np.any(b[:, 0] >= b[:, 1]):
        raise ValueError(f"bounds must be three finite (low, high) pairs with low < high for "
                         f"(Tp, Th, td) [s], got {b.tolist()}")
    if objective is not None:
        dom = objective.domain
        for c, name in enumerate(PARAM_NAMES):
            if b[c, 0] < dom[c, 0] - 1e-12 or b[c, 1] > dom[c, 1] + 1e-12:
                raise ValueError(f"bounds for {name} must lie in [{dom[c, 0]:g}, "
                                 f"{dom[c, 1]:g}] s (preview grid / 2 dt), got "
                                 f"[{b[c, 0]:g}, {b[c, 1]:g}]")
    return b


__all__ = ["CHANNELS", "DEFAULT_BOUNDS", "OBJECTIVES", "PARAM_NAMES", "ObjectiveConfig",
           "ReplayObjective", "check_bounds", "vehicle_error_maps"]


# ---- the population memo of ``ReplayObjective.__call__`` (compiled: issue 13 — its numpy
# version's dozen small calls per generation cost more than RCQGA's own arithmetic) ----------
@numba.njit(cache=True, nogil=True)
def _memo_plan(X, XB, lo, hi, MB, MC):  # pragma: no cover - compiled
    """Rows of X (P, 3) that repeat bit for bit (XB: X's int64 bit patterns), within X or
    from the previous call's rows MB with costs MC; and whether X is inside [lo, hi] (NaN is
    not).

    Returns ``slot`` (P,): each row's index among the distinct rows; ``first``: the row of X
    where each distinct row first occurs; ``cost``: the distinct rows' costs (those found in
    the memo filled in); ``todo``: the distinct rows to replay; ``inside``.
    """
    P = XB.shape[0]
    for i in range(P):
        for c in range(3):
            if not (X[i, c] >= lo[c] and X[i, c] <= hi[c]):
                return (np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0),
                        np.empty(0, np.int64), False)
    slot = np.empty(P, dtype=np.int64)
    first = np.empty(P, dtype=np.int64)
    cost = np.empty(P)
    todo = np.empty(P, dtype=np.int64)
    nu, nt = 0, 0
    for i in range(P):
        a, b, c = XB[i, 0], XB[i, 1], XB[i, 2]
        u = -1
        for j in range(nu):
            r = first[j]
            if XB[r, 0] == a and XB[r, 1] == b and XB[r, 2] == c:
                u = j
                break
        if u < 0:
            u = nu
            first[nu] = i
            nu += 1
            hit = -1
            for m in range(MB.shape[0]):
                if MB[m, 0] == a and MB[m, 1] == b and MB[m, 2] == c:
                    hit = m
                    break
            if hit >= 0:
                cost[u] = MC[hit]
            else:
                todo[nt] = u
                nt += 1
        slot[i] = u
    return slot, first[:nu], cost[:nu], todo[:nt], True


@numba.njit(cache=True, nogil=True)
def _memo_store(cost, todo, S, w, norms):  # pragma: no cover - compiled
    """cost[todo] from the per-channel sums S, as ``ReplayObjective.cost_from_sse``."""
    for t in range(todo.size):
        out = 0.0
        for c in range(3):
            if w[c] > 0:
                out += w[c] * S[t, c] / norms[c]
        cost[todo[t]] = out
