"""Uncertainty of identified driver parameters from the δ_sw channel's likelihood (DESIGN.md §4).

Under white Gaussian steering noise of unknown variance σ² the replay residual r(θ) = δ_sw − δ̂_sw
is the innovation at the true θ, and −2 log L(θ) = n log RSS(θ) + const with σ² profiled out. So:

``profile`` (default for ``objective="ml"``)
    Profile-likelihood intervals: for a linear quantity g(θ) = aᵀθ (each parameter, T_p − t_d and
    T_h + t_d) the interval is {c : n log(RSS_g(c) / RSS_min) ≤ χ²₁(level)}, RSS_g(c) minimised
    over the other two directions with g(θ) = c held. The end points are found by Brent's method
    on the signed root, starting from the Wald estimate.
``wald``
    σ̂² (JᵀJ)⁻¹ with J = ∂r/∂θ of the δ_sw channel alone (valid there — the stacked J_E Jacobian is
    not, because its vehicle channels are filtered copies of the same residual).
``bootstrap`` (default for ``objective="paper"``)
    Parametric bootstrap: closed-loop simulations at θ̂ with noise σ̂ on the records' roads and
    speeds, each re-identified with the same objective (least squares from θ̂); basic
    (bias-correcting) or percentile intervals. It measures the estimator actually used — for
    J_E that includes its bias.

Also: :func:`whiteness` (residual autocorrelation and the Ljung–Box test).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
import scipy.optimize
import scipy.stats

from .base import EvaluationCounter
from .baselines import gauss_newton_least_squares
from .objective import ReplayObjective

QUANTITIES: dict[str, tuple[float, float, float]] = {
    "Tp": (1.0, 0.0, 0.0), "Th": (0.0, 1.0, 0.0), "td": (0.0, 0.0, 1.0),
    "Tp-td": (1.0, 0.0, -1.0), "Th+td": (0.0, 1.0, 1.0)}
"""The reported quantities as linear functionals a of θ = (T_p, T_h, t_d)."""
# parametrisation with g held: the dependent coordinate and the free ones
_DEPENDENT = {"Tp": 0, "Th": 1, "td": 2, "Tp-td": 0, "Th+td": 2}


@dataclass(frozen=True)
class Interval:
    """A confidence interval [s] of one quantity.

    ``at_bound`` marks an end that reached the search box (the interval is then open there).
    ``flag`` is "" or "unresolved": the profile computation was still finding new minima of a
    flat or multimodal likelihood when it stopped (see :func:`profile_intervals`).
    """

    estimate: float
    low: float
    high: float
    level: float
    method: str
    at_bound: tuple[bool, bool] = (False, False)
    flag: str = ""

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high

    @property
    def width(self) -> float:
        return self.high - self.low

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["at_bound"] = list(self.at_bound)
        return d


_UNLIMITED = 2**62  # the interval computations have no evaluation budget, only a count


class IntervalCounter(EvaluationCounter):
    """:class:`EvaluationCounter` of the interval computations, with a lean single-point path.

    The interval computations make thousands of sequential single-point Gauss–Newton calls
    (Levenberg–Marquardt and trust-region steps). For one point, :meth:`gauss_newton` calls
    :meth:`ReplayObjective.normal_equations_point` (the same kernel, the same numbers) and does
    the counter's bookkeeping inline, and it replays a point only once: a point evaluated
    before (bit for bit: minima whose covariance is computed again, descents that revisit a
    point) returns the stored terms. Every call is counted (1 + D evaluations) whether it was
    replayed or not, so the counts are those of one replay per call.
    """

    def __init__(self, obj: ReplayObjective) -> None:
        super().__init__(lambda X: obj.sse(X, paper=False)[:, 0], _UNLIMITED,
                         residuals=obj.raw_residuals, gauss_newton=obj.normal_equations,
                         keep_history=False)
        self._obj = obj
        self._seen: dict[bytes, tuple[float, np.ndarray, np.ndarray]] = {}
        self._rss: dict[bytes, float] = {}  # evaluate()'s RSS by point
        self.n_replayed = 0  # single-point Gauss-Newton calls actually replayed
        self.n_rows_replayed = 0  # rows of evaluate() actually replayed

    def evaluate(self, X: Any) -> np.ndarray:
        """RSS of a population (P, 3) as :meth:`EvaluationCounter.evaluate` (counts P), each
        distinct point replayed once per counter: the segments of :func:`merge_basins`
        between the same two minima are tested again in later passes (30–50 % of its rows on
        gentle records). A row's RSS does not depend on the other rows of its population (the
        kernel's arithmetic is per candidate), so the numbers are those of a full replay."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if (self.callback is not None or self.stopped_by_callback or X.ndim != 2
                or X.shape[1] != 3):
            return super().evaluate(X)
        self._reserve(X.shape[0])
        keys = [x.tobytes() for x in X]
        todo: dict[bytes, int] = {}
        for i, k in enumerate(keys):
            if k not in self._rss and k not in todo:
                todo[k] = i
        if todo:
            rows = np.ascontiguousarray(X[list(todo.values())])
            fr = np.asarray(self.fun(rows), dtype=float).reshape(-1)
            if fr.shape[0] != rows.shape[0]:
                raise ValueError(f"the objective returned {fr.shape[0]} values for "
                                 f"{rows.shape[0]} points")
            for k, v in zip(todo, fr.tolist()):
                self._rss[k] = v
            self.n_rows_replayed += len(todo)
        f = np.array([self._rss[k] for k in keys])
        self._record(X, f)
        return f

    __call__ = evaluate

    def gauss_newton(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f (P,), g (P, 3), A (P, 3, 3)) as :meth:`EvaluationCounter.gauss_newton`."""
        X = np.asarray(X, dtype=float)
        if X.shape != (1, 3) or self.stopped_by_callback or self.callback is not None:
            return super().gauss_newton(X)
        f, g, A = self._point(X[0], X.tobytes())
        return np.array([f]), g[None, :].copy(), A[None, :, :].copy()

    def _point(self, x: np.ndarray, key: bytes) -> tuple[float, np.ndarray, np.ndarray]:
        hit = self._seen.get(key)
        if hit is None:
            f, g, A = self._obj.normal_equations_point(x)
            g.flags.writeable = False  # stored and handed out by terms_point: never changed
            A.flags.writeable = False
            hit = self._seen[key] = (f, g, A)
            self.n_replayed += 1
        f = hit[0]
        # EvaluationCounter._record's lean path (no history, no callback) for one point
        self.n_evals += 4
        self.n_batches += 1
        if f < self.best_f:  # a NaN or inf RSS never is
            self.best_f = f
            self.best_x = np.array(x, dtype=float)
        return hit

    def terms_point(self, x: Any) -> tuple[float, np.ndarray, np.ndarray]:
        """:meth:`gauss_newton` of one point x (3,) as (RSS, g (3,), A (3, 3)): the same
        numbers and the same counting, without packing them into populations of one and
        unpacking them again (the thousands of single-point calls of least squares and the
        profile walks). g and A are the stored arrays, read-only."""
        x = np.asarray(x, dtype=float)
        if x.shape != (3,) or self.stopped_by_callback or self.callback is not None:
            f, g, A = self.gauss_newton(x[None, :])
            return float(f[0]), g[0], A[0]
        return self._point(x, x.tobytes())


def interval_counter(obj: ReplayObjective) -> EvaluationCounter:
    """The evaluation counter of the interval computations on ``obj``'s δ_sw channel.

    Its cost is the raw RSS (``sse(X, paper=False)[:, 0]``), its residuals the raw δ_sw
    residuals and its Gauss–Newton terms :meth:`ReplayObjective.normal_equations` (one replay
    with forward-mode derivatives, counted 1 + 3 evaluations; see :class:`IntervalCounter`).
    ``best_x``/``best_f`` track the lowest RSS seen by any computation on it.
    """
    return IntervalCounter(obj)


def bounded_lm(terms: Callable[[np.ndarray], tuple[float, np.ndarray, np.ndarray]],
               x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, rtol: float = 1e-13,
               max_iter: int = 200) -> tuple[np.ndarray, float]:
    """Projected Levenberg–Marquardt on exact Gauss–Newton terms ``terms(x) -> (f, g, A)``.

    Marquardt's scaled damping; coordinates on a bound whose gradient points outwards are held.
    Each trial point is one ``terms`` call (an accepted step has its Jacobian already). Stops
    when an accepted step improves f by at most ``rtol`` relative, the step is below 1e-10 of
    the box, the damping exceeds 1e8 or after ``max_iter`` trial points. Returns (x, f).
    """
    span = hi - lo
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    f, g, A = terms(x)
    mu = 1e-4
    for _ in range(max_iter):
        free = ~(((x <= lo) & (g > 0)) | ((x >= hi) & (g < 0)))
        if not free.any():
            break
        Af = A[np.ix_(free, free)]
        step = np.zeros_like(x)
        try:
            step[free] = -np.linalg.solve(Af + mu * np.diag(np.diag(Af) + 1e-300), g[free])
        except np.linalg.LinAlgError:
            mu *= 10.0
            continue
        xt = np.clip(x + step, lo, hi)
        if np.all(np.abs(xt - x) <= 1e-10 * span) or not np.all(np.isfinite(xt)):
            break
        ft, gt, At = terms(xt)
        if ft < f:
            done = f - ft <= rtol * f
            x, f, g, A = xt, ft, gt, At
            mu = max(mu / 3.0, 1e-12)
            if done:
                break
        else:
            mu *= 10.0
            if mu > 1e8:
                break
    return x, f


def _terms_point(c: EvaluationCounter) -> Callable[[np.ndarray], tuple[float, np.ndarray,
                                                                        np.ndarray]]:
    """``x (3,) -> (f, g (3,), A (3, 3))`` of the counter: :meth:`IntervalCounter.terms_point`,
    or its population-of-one ``gauss_newton`` for another counter."""
    tp = getattr(c, "terms_point", None)
    if tp is not None:
        return tp

    def point(x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        f, g, A = c.gauss_newton(np.asarray(x, dtype=float)[None, :])
        return float(f[0]), g[0], A[0]

    return point


def ml_refine(obj: ReplayObjective, x: np.ndarray, bounds: np.ndarray, *, max_nfev: int = 200,
              tol: float = 1e-15, counter: EvaluationCounter | None = None,
              method: str = "trf") -> tuple[np.ndarray, float, int]:
    """Bounded least squares on the raw δ_sw residuals from x: (θ_ml, RSS_min, n_evals).

    On the exact Gauss–Newton terms of the replay (one forward-mode replay per trial point).
    ``method="trf"``: scipy's trust-region reflective method (the compressed problem of
    :func:`~.baselines.gauss_newton_least_squares`; ``tol`` is its ftol = xtol = gtol, default
    1e-15, tight; ``max_nfev`` its cap on function evaluations), for searches from far away.
    ``method="lm"``: :func:`bounded_lm` (``tol`` its relative RSS improvement at which it
    stops), about 4× less overhead per iteration, for local descents from nearby points.
    """
    c = counter if counter is not None else interval_counter(obj)
    n0 = c.n_evals
    lo, hi = bounds[:, 0], bounds[:, 1]
    seen: dict[bytes, float] = {}

    point = _terms_point(c)

    def terms(z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        f, g, A = point(z)
        seen[z.tobytes()] = f
        return f, g, A

    x = np.asarray(x, dtype=float)
    if method == "lm":
        xr, rss = bounded_lm(terms, x, lo, hi, rtol=tol, max_iter=max_nfev)
        return xr, float(rss), c.n_evals - n0
    res = gauss_newton_least_squares(terms, x, lo, hi, ftol=tol, xtol=tol, gtol=tol,
                                     max_nfev=max_nfev)
    key = res.x.tobytes()
    rss = seen[key] if key in seen else float(c.evaluate(res.x[None, :])[0])
    return res.x, rss, c.n_evals - n0


def wald_covariance(obj: ReplayObjective, x: np.ndarray, bounds: np.ndarray, *,
                    counter: EvaluationCounter | None = None
                    ) -> tuple[np.ndarray, float, int]:
    """σ̂² (JᵀJ)⁻¹ of the δ_sw channel at x, σ̂² = RSS/(n − 3); returns (cov, σ̂, n_evals).

    J is the exact (forward-mode) Jacobian of the raw residuals.
    """
    c = counter if counter is not None else interval_counter(obj)
    n0 = c.n_evals
    x = np.asarray(x, dtype=float)
    f, _, A = c.gauss_newton(x[None, :])
    rss = float(f[0])
    n = obj.n_est
    s2 = rss / max(n - x.size, 1)
    JtJ = A[0]
    try:
        cov = s2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        cov = s2 * np.linalg.pinv(JtJ)
    return cov, math.sqrt(s2), c.n_evals - n0


def _wald_interval(name: str, x: np.ndarray, cov: np.ndarray, level: float) -> Interval:
    a = np.array(QUANTITIES[name])
    g = float(a @ x)
    se = math.sqrt(max(float(a @ cov @ a), 0.0))
    z = scipy.stats.norm.ppf(0.5 + level / 2)
    return Interval(g, g - z * se, g + z * se, level, "wald")


def wald_intervals(obj: ReplayObjective, x: np.ndarray, bounds: np.ndarray, level: float = 0.95
                   ) -> tuple[dict[str, Interval], int]:
    cov, _, n = wald_covariance(obj, x, bounds)
    return {k: _wald_interval(k, x, cov, level) for k in QUANTITIES}, n


class _Profile:
    """RSS minimised over the other two directions with one linear quantity g(θ) = c held.

    With z the free coordinates, θ(c, z) = b(c) + M z is affine, so the Gauss–Newton terms in z
    are Mᵀg and MᵀAM of the replay's exact terms in θ.
    """

    def __init__(self, c: EvaluationCounter, name: str, bounds: np.ndarray) -> None:
        self.c = c
        self.a = np.array(QUANTITIES[name])
        self.dep = _DEPENDENT[name]
        self.free = [j for j in range(3) if j != self.dep]
        self.bounds = bounds
        M = np.zeros((3, 2))
        for i, j in enumerate(self.free):
            M[j, i] = 1.0
            M[self.dep, i] = -self.a[j] / self.a[self.dep]
        self.M = M
        # scalars of theta() and the box for _terms' lean path
        self._af = (float(self.a[self.free[0]]), float(self.a[self.free[1]]))
        self._ad = float(self.a[self.dep])
        self._box = tuple((float(bounds[j, 0]), float(bounds[j, 1])) for j in range(3))
        self._point = _terms_point(c)
        self._MT = M.T  # the same view M.T gives: the same matmul

    def theta(self, cval: float, z: np.ndarray) -> np.ndarray:
        """θ with the free coordinates z and g(θ) = cval."""
        th = np.empty(3)
        th[self.free] = z
        rest = sum(self.a[j] * th[j] for j in self.free)
        th[self.dep] = (cval - rest) / self.a[self.dep]
        return th

    def free_bounds(self, cval: float) -> tuple[np.ndarray, np.ndarray]:
        lo = self.bounds[self.free, 0].copy()
        hi = self.bounds[self.free, 1].copy()
        dlo, dhi = self.bounds[self.dep]
        ad = self.a[self.dep]
        for i, j in enumerate(self.free):
            aj = self.a[j]
            if aj == 0:
                continue
            # dep = (cval − aj z_j)/ad ∈ [dlo, dhi]  ⇔  z_j within the interval below
            e1 = (cval - ad * dlo) / aj
            e2 = (cval - ad * dhi) / aj
            lo[i] = max(lo[i], min(e1, e2))
            hi[i] = min(hi[i], max(e1, e2))
        return lo, hi

    def feasible(self, cval: float) -> bool:
        lo, hi = self.free_bounds(cval)
        return bool(np.all(lo < hi))

    def _terms(self, cval: float, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        # θ = theta(cval, z) clipped to the box (the rounding of the dependent coordinate), in
        # float arithmetic: the same operations in the same order as theta()'s numpy scalars
        # (Python's sum starts at 0) and np.clip's max-then-min, so the same bits
        z0, z1 = float(z[0]), float(z[1])
        af0, af1 = self._af
        rest = 0 + af0 * z0
        rest = rest + af1 * z1
        th = [0.0, 0.0, 0.0]
        th[self.free[0]] = z0
        th[self.free[1]] = z1
        th[self.dep] = (cval - rest) / self._ad
        (l0, h0), (l1, h1), (l2, h2) = self._box
        x = np.array([min(max(th[0], l0), h0), min(max(th[1], l1), h1),
                      min(max(th[2], l2), h2)])
        f, g, A = self._point(x)
        MT = self._MT
        return f, MT @ g, MT @ A @ self.M

    def solve(self, cval: float, z0: np.ndarray, rtol: float = 1e-9
              ) -> tuple[float, np.ndarray]:
        """(min RSS, argmin z) at g = cval: bounded Levenberg–Marquardt from z0.

        Each trial point is one replay with its exact Gauss–Newton terms (so an accepted step
        has its Jacobian already); it stops when the RSS improves by less than ``rtol``
        relative (1e-9: LR = n log(RSS/RSS_min) to ~1e-5 for n ≈ 6000) or the step is below
        1e-10 of the box. Two free coordinates: the damped 2×2 system is solved in closed form.
        """
        lo, hi = self.free_bounds(cval)
        if not (lo[0] < hi[0] and lo[1] < hi[1]):
            return math.inf, z0
        s0, s1 = 1e-10 * float(hi[0] - lo[0]), 1e-10 * float(hi[1] - lo[1])
        z = np.clip(np.asarray(z0, dtype=float), lo, hi)
        f, g, A = self._terms(cval, z)
        # B = A + S: the Gauss-Newton matrix plus a structured secant estimate S of the
        # residual-curvature term Σ r ∇²r (PSB update from the exact gradients), which the
        # Gauss-Newton step misses on a large-residual, weakly curved profile
        # (S is kept as an array for the matrix product and as its four entries; the update
        # below is S's elementwise numpy expression written per entry: the same bits)
        S = np.zeros((2, 2))
        S00 = S01 = S10 = S11 = 0.0
        mu = 1e-4
        for _ in range(40):
            g0, g1 = float(g[0]), float(g[1])
            free0 = not ((z[0] <= lo[0] and g0 > 0) or (z[0] >= hi[0] and g0 < 0))
            free1 = not ((z[1] <= lo[1] and g1 > 0) or (z[1] >= hi[1] and g1 < 0))
            if not (free0 or free1):
                break
            A00, A11 = float(A[0, 0]), float(A[1, 1])
            a00 = (A00 + S00) + mu * (A00 + 1e-300)  # B = A + S, damped
            a11 = (A11 + S11) + mu * (A11 + 1e-300)
            a01 = float(A[0, 1]) + S01
            if free0 and free1:
                det = a00 * a11 - a01 * a01
                if not (det > 0 and a00 > 0 and math.isfinite(det)):
                    mu *= 10.0
                    if mu > 1e8:
                        break
                    continue
                d0 = -(a11 * g0 - a01 * g1) / det
                d1 = -(a00 * g1 - a01 * g0) / det
            elif free0:
                if not a00 > 0:
                    mu *= 10.0
                    continue
                d0, d1 = -g0 / a00, 0.0
            else:
                if not a11 > 0:
                    mu *= 10.0
                    continue
                d0, d1 = 0.0, -g1 / a11
            zt = np.array([min(max(z[0] + d0, lo[0]), hi[0]), min(max(z[1] + d1, lo[1]), hi[1])])
            if abs(zt[0] - z[0]) <= s0 and abs(zt[1] - z[1]) <= s1:
                break
            ft, gt, At = self._terms(cval, zt)
            st = zt - z
            ss = float(st @ st)
            if ss > 0 and math.isfinite(ft):
                rr = (gt - g) - At @ st - S @ st
                # S + (rr stᵀ + st rrᵀ)/ss − (rrᵀst) st stᵀ/ss², entry by entry
                dd = float(rr @ st)
                q = ss * ss
                r0, r1 = float(rr[0]), float(rr[1])
                t0, t1 = float(st[0]), float(st[1])
                S00 = (S00 + (r0 * t0 + t0 * r0) / ss) - (dd * (t0 * t0)) / q
                S01, S10 = ((S01 + (r0 * t1 + t0 * r1) / ss) - (dd * (t0 * t1)) / q,
                            (S10 + (r1 * t0 + t1 * r0) / ss) - (dd * (t1 * t0)) / q)
                S11 = (S11 + (r1 * t1 + t1 * r1) / ss) - (dd * (t1 * t1)) / q
                S = np.array([[S00, S01], [S10, S11]])
            if ft < f:
                done = f - ft <= rtol * f
                z, f, g, A = zt, ft, gt, At
                mu = max(mu / 3.0, 1e-12)
                if done:
                    break
            else:
                mu *= 10.0
                if mu > 1e8:
                    break
        return f, z


def _feasible_limit(prof: _Profile, g_hat: float, sign: float) -> float:
    """The farthest value of the quantity inside the box in direction ``sign`` (bisection)."""
    b = prof.bounds
    corner = np.where(prof.a * sign > 0, b[:, 1], b[:, 0])
    far = float(prof.a @ corner)
    if prof.feasible(far - sign * 1e-12 * max(1.0, abs(far))):
        return far - sign * 1e-12 * max(1.0, abs(far))
    lo_v, hi_v = g_hat, far
    for _ in range(80):
        mid = 0.5 * (lo_v + hi_v)
        if prof.feasible(mid):
            lo_v = mid
        else:
            hi_v = mid
    return lo_v


WALK_RTOL = 1e-7
"""Relative RSS tolerance of the constrained fits along a walk (LR to ~n·1e-7 ≈ 6e-4): they
only bracket the exit, which is then found with the tight default (1e-9)."""


@dataclass
class _Walk:
    """A profile walked from one local minimum in one direction: every solved point."""

    c: list[float]
    rss: list[float]
    z: list[np.ndarray]
    lim: float
    at_lim: bool  # the last point is the box limit
    refined: dict[float, tuple[float, bool]]  # exit per RSS_min (regula falsi is RSS_min-bound)


def _walk(prof: _Profile, x0: np.ndarray, rss0: float, rss_ref: float, n: int, q: float,
          se: float, sign: float, stop_lr: float, max_steps: int) -> _Walk:
    """Walk the profile from the local minimum x0 in one direction with continuation.

    Steps of 0.8 Wald standard errors (1.5× longer each step outside {LR ≤ q}), each started
    from the linear extrapolation of the last two solutions, until LR > ``stop_lr`` (LR relative
    to ``rss_ref``) or the box. The points are kept, so the exit can be found again for any
    lower RSS_min (LR only grows then, and the walk went far enough).
    """
    g0 = float(prof.a @ x0)
    lim = _feasible_limit(prof, g0, sign)
    span = abs(lim - g0)
    w = _Walk([g0], [rss0], [x0[prof.free].copy()], lim, span <= 0, {})
    if span <= 0:
        return w

    def lr_of(rss: float) -> float:
        return n * math.log(rss / rss_ref) if math.isfinite(rss) else math.inf

    h = min(max(0.8 * se, 1e-4 * span), span / 4.0) if math.isfinite(se) and se > 0 \
        else span / 20.0
    c_prev, z_prev = g0, x0[prof.free].copy()
    c_old, z_old = None, None  # the point before: linear extrapolation of the warm start
    for _ in range(max_steps):
        c_new = c_prev + sign * h
        at_lim = (c_new - lim) * sign >= 0
        if at_lim:
            c_new = lim
        guess = z_prev if c_old is None else \
            z_prev + (z_prev - z_old) * (c_new - c_prev) / (c_prev - c_old)
        rss, z_new = prof.solve(c_new, guess, rtol=WALK_RTOL)
        w.c.append(c_new)
        w.rss.append(rss)
        w.z.append(z_new)
        w.at_lim = at_lim
        lr = lr_of(rss)
        c_old, z_old = c_prev, z_prev
        c_prev, z_prev = c_new, z_new
        if at_lim or lr > stop_lr:
            break
        if lr > q:  # outside the set: walk faster towards a possible second dip
            h *= 1.5
    return w


def _exit(prof: _Profile, w: _Walk, rss_min: float, n: int, q: float
          ) -> tuple[float | None, bool, list[tuple[np.ndarray, float]]]:
    """The outermost exit of a walk from {LR ≤ q} (LR relative to ``rss_min``).

    Returns (exit value or None if the walk never was inside, whether the walk ended inside
    the set at the box, the θ and RSS of the last point inside before each exit). The exit is
    refined by two regula-falsi steps on the signed root √LR − √q, which is nearly linear in
    the quantity (exactly, for a quadratic log-likelihood), with continuation from the inner
    point.
    """
    lr = [n * math.log(r / rss_min) if math.isfinite(r) else math.inf for r in w.rss]
    inside_pts = [(prof.theta(w.c[i], w.z[i]), w.rss[i]) for i in range(len(lr) - 1)
                  if lr[i] <= q < lr[i + 1]]
    if lr[-1] <= q and w.at_lim:
        inside_pts.append((prof.theta(w.c[-1], w.z[-1]), w.rss[-1]))
        return w.lim, True, inside_pts
    cross = [i for i in range(len(lr) - 1) if lr[i] <= q < lr[i + 1]]
    if not cross:
        return None, False, inside_pts
    if rss_min in w.refined:
        e, at_box = w.refined[rss_min]
        return e, at_box, inside_pts
    i = cross[-1]
    ca, cb, zs, la, lb = w.c[i], w.c[i + 1], w.z[i], lr[i], lr[i + 1]

    def f(cv: float) -> float:
        r, _ = prof.solve(cv, zs)
        lr_c = n * math.log(max(r, rss_min) / rss_min) if math.isfinite(r) else math.inf
        return math.sqrt(max(lr_c, 0.0)) - math.sqrt(q)

    rq = math.sqrt(q)
    fa, fb = math.sqrt(max(la, 0.0)) - rq, math.sqrt(lb) - rq if math.isfinite(lb) else 1.0
    for _ in range(2):
        if not fa < 0 < fb:
            break
        cm = ca + (cb - ca) * (-fa) / (fb - fa)
        fm = f(cm)
        if fm < 0:
            ca, fa = cm, fm
        else:
            cb, fb = cm, fm
    if fa < 0 < fb:
        e = float(ca + (cb - ca) * (-fa) / (fb - fa))
    else:
        e = float(ca if abs(fa) < abs(fb) else cb)
    w.refined[rss_min] = (e, False)
    return e, False, inside_pts


def local_minima(obj: ReplayObjective, bounds: np.ndarray, x_start: np.ndarray,
                 n_starts: int, rng: np.random.Generator, c: EvaluationCounter | None = None
                 ) -> list[tuple[np.ndarray, float]]:
    """Distinct local minima of the δ_sw RSS from x_start and ``n_starts`` Sobol' starts.

    Sorted by RSS; two minima closer than 1e-3 of the box in every coordinate are one.
    """
    from scipy.stats import qmc

    c = c if c is not None else interval_counter(obj)
    lo, hi = bounds[:, 0], bounds[:, 1]
    starts = [np.asarray(x_start, dtype=float)]
    if n_starts > 0:
        m = max(0, math.ceil(math.log2(n_starts)))
        Z = qmc.Sobol(3, scramble=True, rng=rng).random_base2(m)[:n_starts]
        starts += list(lo + Z * (hi - lo))
    found: list[tuple[np.ndarray, float]] = []
    for i, x0 in enumerate(starts):
        x, rss, _ = ml_refine(obj, x0, bounds, tol=1e-15 if i == 0 else 1e-13, counter=c)
        if all(np.any(np.abs(x - y) > 1e-3 * (hi - lo)) for y, _ in found):
            found.append((x, rss))
    return merge_basins(obj, found, c)


MERGE_LR = 0.05
"""Barrier height (in LR = n log RSS units) below which two minima count as one basin."""


def merge_basins(obj: ReplayObjective, minima: list[tuple[np.ndarray, float]],
                 c: EvaluationCounter | None = None, n_points: int = 8
                 ) -> list[tuple[np.ndarray, float]]:
    """Drop the minima that lie in the basin of a lower one; sorted by RSS.

    On a flat valley least squares stops at many points along its floor (weakly identified
    records: tens of "minima" with LR a few hundredths apart). A minimum b is in the basin of a
    lower one a when the RSS on the straight segment between them (``n_points`` interior
    points, one population call) stays below RSS_b·exp(``MERGE_LR``/n): walking the profiles
    from b would follow the same valley as from a.
    """
    c = c if c is not None else interval_counter(obj)
    n = obj.n_est
    ts = np.linspace(0.0, 1.0, n_points + 2)[1:-1]
    kept: list[tuple[np.ndarray, float]] = []
    for x, r in sorted(minima, key=lambda t: t[1]):
        if kept:
            P = np.concatenate([a[None] + ts[:, None] * (x - a)[None] for a, _ in kept])
            seg = c.evaluate(P).reshape(len(kept), n_points).max(axis=1)
            if np.any(n * np.log(np.maximum(seg, r) / r) <= MERGE_LR):
                continue
        kept.append((x, r))
    return kept


def profile_intervals(obj: ReplayObjective, x_ml: np.ndarray, bounds: np.ndarray,
                      level: float = 0.95, rss_min: float | None = None,
                      quantities: tuple[str, ...] = tuple(QUANTITIES), *,
                      n_starts: int = 8, rng: np.random.Generator | None = None,
                      stop_lr: float | None = None, max_steps: int = 200,
                      max_restarts: int = 4, cutoffs: dict[str, float] | None = None
                      ) -> tuple[dict[str, Interval], int, np.ndarray]:
    """Profile-likelihood intervals of the δ_sw channel, aware of several modes.

    The likelihood of (T_h, t_d) can have several local maxima (lag and delay trade off). The
    confidence set {θ : LR(θ) ≤ χ²₁(level)}, LR = n log(RSS/RSS_min), then has one component
    per mode inside it, and each contains a local minimum of the RSS. So: (1) find the distinct
    local minima (least squares from ``x_ml`` and ``n_starts`` Sobol' points); (2) from every
    minimum inside the set, walk the profile of each quantity to both sides with continuation
    (steps of 0.8 Wald standard errors, until LR > ``stop_lr``, default q + 3, or the box);
    (3) report the hull of the covered values (method "profile-multimodal" when more than one
    mode contributed). A walk that finds a lower RSS adds that minimum; a walk that crossed into
    another mode's basin (its last point inside the set descends to a minimum not yet known)
    adds that minimum; then another pass walks from the new minima only (the stored walks are
    reused: their exits are recomputed for the new RSS_min), up to ``max_restarts`` passes.

    If minima are still being found after the last pass (a very flat or multimodal
    likelihood, common on gentle roads) the intervals are the hull of every walk inside the set
    of the lowest RSS found, and carry ``flag="unresolved"``: a lower RSS_min elsewhere would
    only shrink that set, so they do not under-state what was explored, but a mode never found
    may be missing. No valid record raises.

    ``cutoffs`` replaces χ²₁(level) by a cut-off per quantity (see :func:`calibrated_cutoffs`).

    Returns (intervals, number of replay evaluations, the global ML point).
    """
    c = interval_counter(obj)
    n = obj.n_est
    rng = rng if rng is not None else np.random.default_rng(0)
    q_chi2 = float(scipy.stats.chi2.ppf(level, 1))
    qs = {name: q_chi2 if cutoffs is None else float(cutoffs[name]) for name in quantities}
    q = max(qs.values())  # minima inside any quantity's set
    label = "profile" if cutoffs is None else "profile-calibrated"
    width = bounds[:, 1] - bounds[:, 0]
    x_ml = np.asarray(x_ml, dtype=float)
    profs = {name: _Profile(c, name, bounds) for name in quantities}
    minima = local_minima(obj, bounds, x_ml, n_starts, rng, c)
    covs: dict[bytes, np.ndarray] = {}
    walks: dict[tuple[bytes, str, float], _Walk] = {}
    basin_checked: list[np.ndarray] = []
    for attempt in range(max_restarts + 2):
        minima.sort(key=lambda t: t[1])
        rss_min = minima[0][1]
        inside = [(x, r) for x, r in minima if n * math.log(r / rss_min) <= q]
        better: list[np.ndarray] = []
        for name in quantities:
            prof = profs[name]
            a = prof.a
            qn = qs[name]
            stop = qn + 3.0 if stop_lr is None else stop_lr
            for x, r in inside:
                if n * math.log(r / rss_min) > qn:  # this mode is outside g's set
                    continue
                kx = x.tobytes()
                if kx not in covs:
                    covs[kx] = wald_covariance(obj, x, bounds, counter=c)[0]
                var = float(a @ covs[kx] @ a)
                se = math.sqrt(var) if var > 0 else math.nan
                for sign in (-1.0, 1.0):
                    key = (kx, name, sign)
                    if key in walks:  # a later pass re-walks only from new minima
                        continue
                    w = _walk(prof, x, r, rss_min, n, qn, se, sign, stop, max_steps)
                    walks[key] = w
                    k = int(np.argmin(w.rss))
                    if w.rss[k] < rss_min * (1.0 - 1e-12):
                        better.append(prof.theta(w.c[k], w.z[k]))
        out, ends_in = _hull(profs, quantities, qs, inside, walks, rss_min, n, level, label)
        if attempt == max_restarts + 1:
            # minima were still being found: the hull over every mode walked, relative to the
            # lowest minimum refined (a lower RSS_min would only shrink the set), flagged
            return ({k: replace(v, flag="unresolved") for k, v in out.items()}, c.n_evals,
                    minima[0][0])
        # new minima: lower points found by the walks, and basins the walks crossed into
        known = [x for x, _ in minima]
        new_min: list[tuple[np.ndarray, float]] = []
        for th in better:
            xr, rr, _ = ml_refine(obj, th, bounds, tol=1e-13, counter=c, method="lm")
            if _is_new(xr, known, new_min, width):
                new_min.append((xr, rr))
        for th, rth, x0, r0 in ends_in:
            if any(np.all(np.abs(th - y) <= 1e-2 * width) for y in basin_checked):
                continue
            basin_checked.append(th)
            if len(merge_basins(obj, [(x0, r0), (th, rth)], c)) == 1:
                continue  # no barrier back to the mode it was walked from: that mode's basin
            xr, rr, _ = ml_refine(obj, th, bounds, tol=1e-13, max_nfev=100, counter=c,
                                  method="lm")
            if n * math.log(rr / min(rss_min, rr)) <= q and _is_new(xr, known, new_min, width):
                new_min.append((xr, rr))
        merged = merge_basins(obj, minima + new_min, c)
        new_min = [(x, r) for x, r in merged if _is_new(x, known, [], width)]
        if not new_min:
            return out, c.n_evals, minima[0][0]
        minima.extend(new_min)
    raise AssertionError("unreachable")  # pragma: no cover


def _is_new(x: np.ndarray, known: list[np.ndarray], new: list[tuple[np.ndarray, float]],
            width: np.ndarray) -> bool:
    """Whether x differs from every known minimum by more than 1e-3 of the box somewhere."""
    return all(np.any(np.abs(x - y) > 1e-3 * width) for y in known + [m for m, _ in new])


def _hull(profs: dict[str, _Profile], quantities: tuple[str, ...], qs: dict[str, float],
          inside: list[tuple[np.ndarray, float]], walks: dict[tuple[bytes, str, float], _Walk],
          rss_min: float, n: int, level: float, label: str
          ) -> tuple[dict[str, Interval], list[tuple[np.ndarray, float, np.ndarray, float]]]:
    """Intervals as the hull over the modes' walks, and (θ, RSS) inside before each exit with
    the (θ, RSS) of the mode walked from."""
    out: dict[str, Interval] = {}
    ends_in: list[tuple[np.ndarray, float, np.ndarray, float]] = []
    x_best = min(inside, key=lambda t: t[1])[0]
    for name in quantities:
        prof = profs[name]
        qn = qs[name]
        lows, highs, lflags, hflags = [], [], [], []
        for x, r in inside:
            if n * math.log(r / rss_min) > qn:
                continue
            g = float(prof.a @ x)
            for sign, ends, flags in ((-1.0, lows, lflags), (1.0, highs, hflags)):
                w = walks[(x.tobytes(), name, sign)]
                e, at_box, pts = _exit(prof, w, rss_min, n, qn)
                ends_in.extend((th, rth, x, r) for th, rth in pts)
                ends.append(g if e is None else e)
                flags.append(at_box)
        lo_i, hi_i = int(np.argmin(lows)), int(np.argmax(highs))
        method = label if len(lows) == 1 else f"{label}-multimodal"
        out[name] = Interval(float(prof.a @ x_best), float(lows[lo_i]), float(highs[hi_i]),
                             level, method, (bool(lflags[lo_i]), bool(hflags[hi_i])))
    return out, ends_in


def calibrated_cutoffs(make_objective: Callable[[Any], ReplayObjective],
                       simulate_like: Callable[[np.random.Generator], Any], x_hat: np.ndarray,
                       bounds: np.ndarray, n_boot: int, rng: np.random.Generator,
                       level: float = 0.95, quantities: tuple[str, ...] = tuple(QUANTITIES),
                       n_starts: int = 8) -> tuple[dict[str, float], np.ndarray, int]:
    """Cut-offs of the profile LR calibrated by parametric bootstrap.

    With several modes in (T_h, t_d) the profile likelihood ratio at the true value is not χ²₁:
    its tail is heavier, and intervals with the χ²₁ cut-off under-cover (t_d and T_p − t_d at
    ~89 % for a nominal 95 %; docs/design-notes.md). Here records are simulated at ``x_hat``
    (``simulate_like(rng)``, closed loop, noise σ̂), and for each the profile LR of every
    quantity at its value in x_hat — the truth of that world — is computed: the global
    minimum from ``n_starts`` Sobol' starts plus x_hat, the constrained minimum from every mode
    found. The cut-off of a quantity is the ``level`` quantile of its replicates (never below
    χ²₁(level)/2, so that a lucky small sample cannot collapse an interval).

    Returns (cut-offs by quantity, the replicate LRs (n_boot, len(quantities)), evaluations).
    """
    x_hat = np.asarray(x_hat, dtype=float)
    lrs = np.empty((n_boot, len(quantities)))
    n_evals = 0
    for bi in range(n_boot):
        ob = make_objective(simulate_like(rng))
        c = interval_counter(ob)
        minima = local_minima(ob, bounds, x_hat, n_starts, rng, c)
        rss_min = minima[0][1]
        for j, name in enumerate(quantities):
            prof = _Profile(c, name, bounds)
            g = float(prof.a @ x_hat)
            best = min(prof.solve(g, x0[prof.free])[0] for x0, _ in minima)
            lrs[bi, j] = ob.n_est * math.log(max(best, rss_min) / rss_min)
        n_evals += c.n_evals
    floor = 0.5 * float(scipy.stats.chi2.ppf(level, 1))
    cut = {name: max(float(np.quantile(lrs[:, j], level)), floor)
           for j, name in enumerate(quantities)}
    return cut, lrs, n_evals


def whiteness(obj: ReplayObjective, x: np.ndarray, lags: int = 25, alpha: float = 0.01
              ) -> dict[str, Any]:
    """Autocorrelation of the δ_sw residuals and the Ljung–Box test (MATLAB ``resid``-like).

    The autocorrelation at lag k pools the products of residual pairs k samples apart that are
    both in the estimation window of the same record. ``white`` is True when the Ljung–Box
    p-value exceeds ``alpha``; ``bound`` is the ±z_{1−α/2}/√n band of the individual lags.
    """
    recs = obj.replay(x)
    num = np.zeros(lags + 1)
    cnt = np.zeros(lags + 1)
    mean_parts = [rp["r"][rp["estimation"]] for rp in recs]
    allr = np.concatenate(mean_parts)
    mu = float(allr.mean()) if allr.size else 0.0
    for rp in recs:
        r = rp["r"] - mu
        m = rp["estimation"]
        for k in range(lags + 1):
            both = m[k:] & m[: m.size - k]
            num[k] += float(np.sum(r[k:][both] * r[: r.size - k][both]))
            cnt[k] += float(both.sum())
    n = int(cnt[0])
    if not num[0] > 0:  # an exactly zero residual (noise-free data at the truth)
        return {"lags": list(range(1, lags + 1)), "acf": [0.0] * lags, "bound": 0.0,
                "ljung_box_Q": 0.0, "p_value": 1.0, "alpha": alpha, "white": True, "n": n,
                "note": "the residual is exactly zero"}
    acf = np.where(cnt > 0, num / np.maximum(cnt, 1), 0.0) / (num[0] / max(cnt[0], 1))
    ks = np.arange(1, lags + 1)
    Q = float(n * (n + 2) * np.sum(acf[1:] ** 2 / np.maximum(n - ks, 1)))
    p = float(scipy.stats.chi2.sf(Q, lags))
    z = float(scipy.stats.norm.ppf(1 - alpha / 2))
    return {"lags": ks.tolist(), "acf": acf[1:].tolist(), "bound": z / math.sqrt(max(n, 1)),
            "ljung_box_Q": Q, "p_value": p, "alpha": alpha, "white": bool(p > alpha), "n": n}


def bootstrap_intervals(estimate: Callable[[Any], np.ndarray], simulate_like: Callable[
        [np.random.Generator], Any], x_hat: np.ndarray, n_boot: int, rng: np.random.Generator,
        level: float = 0.95, kind: str = "basic") -> tuple[dict[str, Interval], np.ndarray]:
    """Parametric-bootstrap intervals.

    ``simulate_like(rng)`` returns synthetic records drawn at x_hat; ``estimate(records)`` the
    re-identified θ. ``kind="basic"`` gives 2ĝ − (upper, lower) quantiles (corrects the
    estimator's bias to first order), ``"percentile"`` the quantiles themselves. Returns the
    intervals and the replicate estimates (n_boot, 3).
    """
    reps = np.array([estimate(simulate_like(rng)) for _ in range(n_boot)])
    out = {}
    alpha = 1 - level
    for name, a in QUANTITIES.items():
        av = np.array(a)
        g = float(av @ x_hat)
        vals = reps @ av
        ql, qh = np.quantile(vals, [alpha / 2, 1 - alpha / 2])
        lo, hi = (2 * g - qh, 2 * g - ql) if kind == "basic" else (ql, qh)
        out[name] = Interval(g, float(lo), float(hi), level, f"bootstrap-{kind}")
    return out, reps


__all__ = ["QUANTITIES", "Interval", "IntervalCounter", "bootstrap_intervals",
           "calibrated_cutoffs", "ml_refine", "profile_intervals", "wald_covariance",
           "wald_intervals", "whiteness"]
