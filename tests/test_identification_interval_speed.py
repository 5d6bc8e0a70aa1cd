"""The lean call paths of the profile intervals (branch ivspeed): the same numbers, bit for bit.

Three shortcuts were added for the thousands of sequential single-point Gauss–Newton calls of
the interval computations: ``ReplayObjective.normal_equations_point`` (one point, buffers kept),
``IntervalCounter`` (inline bookkeeping, exact repeats replayed once but counted) and scipy's
``trf`` called without ``least_squares``' wrappers. Each is checked here against the general
path it replaces, and the whole ``profile_intervals`` against a run on the general paths.
"""

import math

import numpy as np
import pytest
import scipy.optimize

from fatigue_sim import DriverParams, Road, VehicleParams, simulate
from fatigue_sim.identification import ReplayObjective
from fatigue_sim.identification import baselines as BL
from fatigue_sim.identification import uncertainty as UN
from fatigue_sim.identification.base import EvaluationCounter
from fatigue_sim.identification.objective import check_bounds

CAR = VehicleParams()


@pytest.fixture(scope="module")
def obj():
    road = Road.preset("large_curvature", seed=0)
    rec = simulate(road, CAR, DriverParams(1.35, 0.15, 0.30, math.radians(1.0)), duration=20.0,
                   seed=5)
    return ReplayObjective(rec, vehicle=CAR)


def _points(obj, n=12, seed=0):
    b = check_bounds(None, obj)
    rng = np.random.default_rng(seed)
    X = b[:, 0] + rng.random((n, 3)) * (b[:, 1] - b[:, 0])
    # t_d/dt within 1e-9 of an integer takes the kernel's per-sample delay index
    return np.vstack([X, [1.2, 0.1, 0.25], [1.35, 0.15, 0.30]])


def _plain_counter(obj):
    """The interval counter as it was: the general EvaluationCounter on normal_equations."""
    return EvaluationCounter(lambda X: obj.sse(X, paper=False)[:, 0], UN._UNLIMITED,
                             residuals=obj.raw_residuals, gauss_newton=obj.normal_equations,
                             keep_history=False)


def test_normal_equations_point_is_bit_identical(obj):
    for x in _points(obj):
        f, g, A = obj.normal_equations(x[None, :])
        f1, g1, A1 = obj.normal_equations_point(x)
        assert f1 == f[0] and np.array_equal(g1, g[0]) and np.array_equal(A1, A[0])
        assert f1 == obj.sse(x[None, :], paper=False)[0, 0]


def test_normal_equations_point_rejects_points_outside_the_domain(obj):
    with pytest.raises(ValueError, match="Th must be in"):
        obj.normal_equations_point(np.array([1.2, -0.1, 0.25]))
    with pytest.raises(ValueError, match="finite"):
        obj.normal_equations_point(np.array([1.2, np.nan, 0.25]))


def test_interval_counter_matches_the_general_counter(obj):
    X = _points(obj)
    lean, plain = UN.interval_counter(obj), _plain_counter(obj)
    assert isinstance(lean, UN.IntervalCounter)
    order = [*range(len(X)), 3, 0, 3]  # exact repeats: replayed once, counted each time
    for i in order:
        a, b = lean.gauss_newton(X[i][None, :]), plain.gauss_newton(X[i][None, :])
        for u, v in zip(a, b):
            assert u.shape == v.shape and np.array_equal(u, v)
        a[1][0, 0] = np.nan  # the caller's copy: the stored terms stay intact
        assert lean.n_evals == plain.n_evals and lean.n_batches == plain.n_batches
        assert lean.best_f == plain.best_f and np.array_equal(lean.best_x, plain.best_x)
    assert lean.n_evals == 4 * len(order) and lean.n_replayed == len(X)
    again = lean.gauss_newton(X[3][None, :])
    assert np.array_equal(again[1], plain.gauss_newton(X[3][None, :])[1])
    # populations take the general path
    for u, v in zip(lean.gauss_newton(X[:3]), plain.gauss_newton(X[:3])):
        assert np.array_equal(u, v)
    assert lean.n_evals == plain.n_evals


def test_interval_counter_evaluates_each_distinct_row_once(obj):
    X = _points(obj)
    lean, plain = UN.interval_counter(obj), _plain_counter(obj)
    batches = [X[:5], np.vstack([X[3:8], X[3:4]]), X[[0, 0, 9]], X[4:5], X]
    for B in batches:
        a, b = lean.evaluate(B), plain.evaluate(B)
        assert a.shape == b.shape and np.array_equal(a, b)
        assert lean.n_evals == plain.n_evals and lean.best_f == plain.best_f
        assert np.array_equal(lean.best_x, plain.best_x)
    assert lean.n_rows_replayed == len(X)
    assert np.array_equal(lean(X[:2]), plain(X[:2]))  # __call__ is evaluate


def _terms_log(obj):
    calls = []

    def terms(x):
        calls.append(x.copy())
        f, g, A = obj.normal_equations(x[None, :])
        return float(f[0]), g[0], A[0]

    return terms, calls


@pytest.mark.parametrize("x0", [(1.0, 0.25, 0.45), (2.2, 0.05, 0.1), (0.5, 0.3, 0.6)])
def test_direct_trf_takes_least_squares_steps_exactly(obj, x0):
    """The same points evaluated, the same result fields, bit for bit."""
    if BL._TRF is None:
        pytest.skip("this scipy's trf has another signature: least_squares itself is called")
    b = check_bounds(None, obj)
    lo, hi = b[:, 0], b[:, 1]
    x0 = np.array(x0)
    t1, c1 = _terms_log(obj)
    new = BL.gauss_newton_least_squares(t1, x0, lo, hi, ftol=1e-13, xtol=1e-13, gtol=1e-13,
                                        max_nfev=200)
    t2, c2 = _terms_log(obj)
    saved = BL._TRF
    try:
        BL._TRF = None  # least_squares itself
        old = BL.gauss_newton_least_squares(t2, x0, lo, hi, ftol=1e-13, xtol=1e-13,
                                            gtol=1e-13, max_nfev=200)
    finally:
        BL._TRF = saved
    assert len(c1) == len(c2) and all(np.array_equal(a, b) for a, b in zip(c1, c2))
    for k in ("x", "cost", "fun", "jac", "grad", "optimality", "active_mask"):
        assert np.array_equal(new[k], old[k]), k
    for k in ("nfev", "njev", "status", "message", "success"):
        assert new[k] == old[k], k


def test_direct_trf_checks_its_start_like_least_squares():
    def terms(x):
        return math.nan, np.zeros(2), np.eye(2)

    lo, hi = np.zeros(2), np.ones(2)
    with pytest.raises(ValueError, match="not finite in the initial point"):
        BL.gauss_newton_least_squares(terms, np.array([0.5, 0.5]), lo, hi, ftol=1e-10,
                                      xtol=1e-10, gtol=1e-10)
    with pytest.raises(ValueError, match="not finite in the initial point"):
        scipy.optimize.least_squares(lambda x: np.array([math.nan, 0.0]), np.array([0.5, 0.5]),
                                     bounds=(lo, hi))


def _reference_solve(self, cval, z0, rtol=1e-9):
    """_Profile.solve as it was before branch ivspeed (numpy B = A + S and PSB update)."""
    lo, hi = self.free_bounds(cval)
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        return math.inf, z0
    s0, s1 = 1e-10 * float(hi[0] - lo[0]), 1e-10 * float(hi[1] - lo[1])
    z = np.clip(np.asarray(z0, dtype=float), lo, hi)
    f, g, A = self._terms(cval, z)
    # B = A + S: the Gauss-Newton matrix plus a structured secant estimate S of the
    # residual-curvature term Σ r ∇²r (PSB update from the exact gradients), which the
    # Gauss-Newton step misses on a large-residual, weakly curved profile
    S = np.zeros((2, 2))
    mu = 1e-4
    for _ in range(40):
        g0, g1 = float(g[0]), float(g[1])
        free0 = not ((z[0] <= lo[0] and g0 > 0) or (z[0] >= hi[0] and g0 < 0))
        free1 = not ((z[1] <= lo[1] and g1 > 0) or (z[1] >= hi[1] and g1 < 0))
        if not (free0 or free1):
            break
        B = A + S
        a00 = float(B[0, 0]) + mu * (float(A[0, 0]) + 1e-300)
        a11 = float(B[1, 1]) + mu * (float(A[1, 1]) + 1e-300)
        a01 = float(B[0, 1])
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
            S = S + (np.outer(rr, st) + np.outer(st, rr)) / ss \
                - float(rr @ st) * np.outer(st, st) / (ss * ss)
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


@pytest.fixture(scope="module")
def gentle():
    """A weakly identified gentle-road record (issue 9's spec): several modes, restarts."""
    road = Road.preset("gentle", seed=11)
    rec = simulate(road, CAR, DriverParams(1.6, 0.12, 0.23, math.radians(0.6)), duration=60.0,
                   seed=0)
    return ReplayObjective(rec, vehicle=CAR)


@pytest.mark.parametrize("which", ["large_curvature", "gentle"])
def test_profile_intervals_are_those_of_the_general_paths(obj, gentle, which, monkeypatch):
    """The whole interval computation (local minima from Sobol' starts, walks, exits, basin
    checks) on the lean paths and on the general ones (and the constrained solver as it was):
    identical intervals, ML point, counts."""
    if which == "gentle":
        obj, x = gentle, np.array([1.55, 0.1, 0.25])
    else:
        x = np.array([1.3, 0.17, 0.28])
    b = check_bounds(None, obj)
    new = UN.profile_intervals(obj, x, b, rng=np.random.default_rng(7))
    monkeypatch.setattr(UN, "interval_counter", _plain_counter)
    monkeypatch.setattr(BL, "_TRF", None)
    old_terms = UN._Profile._terms

    def general_terms(self, cval, z):  # the theta()/np.clip form it replaced
        th = np.clip(self.theta(cval, z), self.bounds[:, 0], self.bounds[:, 1])
        f, g, A = self.c.gauss_newton(th[None, :])
        return float(f[0]), self.M.T @ g[0], self.M.T @ A[0] @ self.M

    monkeypatch.setattr(UN._Profile, "_terms", general_terms)
    monkeypatch.setattr(UN._Profile, "solve", _reference_solve)
    old = UN.profile_intervals(obj, x, b, rng=np.random.default_rng(7))
    assert UN._Profile._terms is general_terms and old_terms is not general_terms
    assert new[1] == old[1] and np.array_equal(new[2], old[2])
    assert new[0] == old[0]  # Interval dataclasses: every field equal (floats ==)


def test_profile_terms_theta_is_bit_identical_to_theta_and_clip():
    """_terms builds θ in float arithmetic; theta() + np.clip give the same bits."""
    b = np.array([[0.4, 2.5], [0.02, 0.35], [0.05, 0.7]])
    rng = np.random.default_rng(1)

    class Record:
        def gauss_newton(self, X):
            self.X = X.copy()
            return np.array([1.0]), np.zeros((1, 3)), np.zeros((1, 3, 3))

    for name in UN.QUANTITIES:
        c = Record()
        p = UN._Profile(c, name, b)
        for _ in range(2000):
            cv = float(rng.uniform(-1.0, 3.0))
            z = rng.uniform(-0.5, 3.0, 2)
            p._terms(cv, z)
            th = np.clip(p.theta(cv, z), b[:, 0], b[:, 1])
            assert th.tobytes() == c.X[0].tobytes()
