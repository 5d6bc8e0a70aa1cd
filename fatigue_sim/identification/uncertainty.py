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
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.optimize
import scipy.stats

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
    """

    estimate: float
    low: float
    high: float
    level: float
    method: str
    at_bound: tuple[bool, bool] = (False, False)

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high

    @property
    def width(self) -> float:
        return self.high - self.low

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["at_bound"] = list(self.at_bound)
        return d


class _Counted:
    """Evaluation count of the interval computations (reported separately)."""

    def __init__(self, obj: ReplayObjective) -> None:
        self.obj = obj
        self.n = 0

    def raw(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        self.n += X.shape[0]
        return self.obj.raw_residuals(X)

    def rss(self, X: np.ndarray) -> np.ndarray:
        X = np.atleast_2d(X)
        self.n += X.shape[0]
        return self.obj.sse(X, paper=False)[:, 0]


def _jacobian(c: _Counted, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, rel: float = 1e-6
              ) -> np.ndarray:
    D = x.size
    h = rel * (hi - lo)
    hp = np.minimum(h, hi - x)
    hm = np.minimum(h, x - lo)
    pts = np.repeat(x[None, :], 2 * D, axis=0)
    for j in range(D):
        pts[2 * j, j] += hp[j]
        pts[2 * j + 1, j] -= hm[j]
    R = c.raw(pts)
    return np.stack([(R[2 * j] - R[2 * j + 1]) / (hp[j] + hm[j]) for j in range(D)], axis=1)


def ml_refine(obj: ReplayObjective, x: np.ndarray, bounds: np.ndarray, *, max_nfev: int = 200
              ) -> tuple[np.ndarray, float, int]:
    """Tight bounded least squares on the raw δ_sw residuals from x: (θ_ml, RSS_min, n_evals)."""
    c = _Counted(obj)
    lo, hi = bounds[:, 0], bounds[:, 1]
    x0 = np.clip(x, lo + 1e-10 * (hi - lo), hi - 1e-10 * (hi - lo))
    res = scipy.optimize.least_squares(
        lambda z: c.raw(z)[0], x0, jac=lambda z: _jacobian(c, z, lo, hi), bounds=(lo, hi),
        method="trf", x_scale=hi - lo, ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=max_nfev)
    rss = float(c.rss(res.x)[0])
    return res.x, rss, c.n


def wald_covariance(obj: ReplayObjective, x: np.ndarray, bounds: np.ndarray
                    ) -> tuple[np.ndarray, float, int]:
    """σ̂² (JᵀJ)⁻¹ of the δ_sw channel at x, σ̂² = RSS/(n − 3); returns (cov, σ̂, n_evals)."""
    c = _Counted(obj)
    J = _jacobian(c, np.asarray(x, dtype=float), bounds[:, 0], bounds[:, 1])
    rss = float(c.rss(x)[0])
    n = obj.n_est
    s2 = rss / max(n - x.size, 1)
    JtJ = J.T @ J
    try:
        cov = s2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        cov = s2 * np.linalg.pinv(JtJ)
    return cov, math.sqrt(s2), c.n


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
    """RSS minimised with one linear quantity held fixed, warm-started along the profile."""

    def __init__(self, c: _Counted, name: str, x_hat: np.ndarray, bounds: np.ndarray,
                 cov: np.ndarray) -> None:
        self.c = c
        self.a = np.array(QUANTITIES[name])
        self.dep = _DEPENDENT[name]
        self.free = [j for j in range(3) if j != self.dep]
        self.bounds = bounds
        self.x_hat = x_hat
        # quadratic-approximation path θ(c) = θ̂ + (c − ĝ) Σa / aᵀΣa: the start of each inner
        # solve, so that the profile is a deterministic function of c
        sa = cov @ self.a
        self.path = sa / float(self.a @ sa)
        self.g_hat = float(self.a @ x_hat)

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

    def rss(self, cval: float) -> float:
        lo, hi = self.free_bounds(cval)
        if not np.all(lo < hi):
            return math.inf
        span = hi - lo
        guess = (self.x_hat + (cval - self.g_hat) * self.path)[self.free]
        z0 = np.clip(guess, lo + 1e-9 * span, hi - 1e-9 * span)
        c = self.c

        def fun(z: np.ndarray) -> np.ndarray:
            return c.raw(self.theta(cval, z))[0]

        def jac(z: np.ndarray) -> np.ndarray:
            h = 1e-6 * span
            hp = np.minimum(h, hi - z)
            hm = np.minimum(h, z - lo)
            pts = []
            for j in range(z.size):
                for s in (hp[j], -hm[j]):
                    zz = z.copy()
                    zz[j] += s
                    pts.append(self.theta(cval, zz))
            R = c.raw(np.array(pts))
            return np.stack([(R[2 * j] - R[2 * j + 1]) / (hp[j] + hm[j])
                             for j in range(z.size)], axis=1)

        res = scipy.optimize.least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf",
                                           x_scale=span, ftol=1e-13, xtol=1e-13, gtol=1e-13,
                                           max_nfev=100)
        return float(2.0 * res.cost)


def profile_intervals(obj: ReplayObjective, x_ml: np.ndarray, bounds: np.ndarray,
                      level: float = 0.95, rss_min: float | None = None,
                      quantities: tuple[str, ...] = tuple(QUANTITIES)
                      ) -> tuple[dict[str, Interval], int]:
    """Profile-likelihood intervals of the δ_sw channel at the ML estimate ``x_ml``.

    Returns the intervals and the number of replay evaluations used.
    """
    c = _Counted(obj)
    n = obj.n_est
    if rss_min is None:
        rss_min = float(c.rss(x_ml)[0])
    q = float(scipy.stats.chi2.ppf(level, 1))
    cov, _, nw = wald_covariance(obj, x_ml, bounds)
    c.n += nw
    out: dict[str, Interval] = {}
    for name in quantities:
        a = np.array(QUANTITIES[name])
        g_hat = float(a @ x_ml)
        se = math.sqrt(max(float(a @ cov @ a), 1e-30))
        ends = []
        flags = []
        for sign in (-1.0, 1.0):
            prof = _Profile(c, name, x_ml, bounds, cov)

            def signed_root(cv: float, prof: _Profile = prof) -> float:
                rss = prof.rss(cv)
                lr = n * math.log(max(rss, rss_min) / rss_min) if math.isfinite(rss) else 1e300
                return math.sqrt(max(lr, 0.0)) - math.sqrt(q)

            # the quantity's feasible range along this direction
            lim = _feasible_limit(prof, g_hat, sign, se)
            step = math.sqrt(q) * se
            inner = g_hat
            cv = g_hat + sign * step
            end, at_bound = None, False
            for _ in range(30):
                if (cv - lim) * sign >= 0:
                    cv = lim
                if signed_root(cv) >= 0:
                    a_, b_ = sorted((inner, cv))
                    try:
                        end = float(scipy.optimize.brentq(signed_root, a_, b_, xtol=1e-4 * se,
                                                          rtol=1e-10, maxiter=60))
                    except ValueError:  # an inner solve that missed its minimum: keep the bracket
                        end = cv
                    break
                if cv == lim:
                    end, at_bound = lim, True
                    break
                inner = cv
                step *= 2.0
                cv = g_hat + sign * step
            if end is None:
                end, at_bound = cv, True
            ends.append(end)
            flags.append(at_bound)
        out[name] = Interval(g_hat, min(ends), max(ends), level, "profile",
                             (flags[0], flags[1]))
    return out, c.n


def _feasible_limit(prof: _Profile, g_hat: float, sign: float, se: float) -> float:
    """The farthest value of the quantity inside the box in direction ``sign`` (bisection)."""
    b = prof.bounds
    a = prof.a
    corner = np.where(a * sign > 0, b[:, 1], b[:, 0])
    far = float(a @ corner)
    lo_v, hi_v = g_hat, far
    if prof.feasible(far):
        return far
    for _ in range(60):
        mid = 0.5 * (lo_v + hi_v)
        if prof.feasible(mid):
            lo_v = mid
        else:
            hi_v = mid
        if abs(hi_v - lo_v) < 1e-9 * max(se, 1e-9):
            break
    return lo_v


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


__all__ = ["QUANTITIES", "Interval", "bootstrap_intervals", "ml_refine", "profile_intervals",
           "wald_covariance", "wald_intervals", "whiteness"]
