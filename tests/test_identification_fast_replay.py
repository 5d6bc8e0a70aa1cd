"""The vectorised replay (issue 13): the same numbers as the kernel it replaced, exact derivatives.

The reference is ``tests/_replay_reference.py``, a frozen copy of the scalar kernel before the
rewrite (one candidate at a time, sample by sample). Costs and residuals must be bit-identical
to it (the new kernel evaluates every expression in the same order; ≤ 1e-12 relative is the
issue's bound, bit-identity is what holds); RCQGA must take the same decisions for fixed seeds;
the forward-mode Jacobian must match central differences where those are accurate.
"""

import math

import _replay_reference as REF
import numpy as np
import pytest
import scipy.optimize

from fatigue_sim import DriverParams, PreviewFollowerDriver, Road, VehicleParams, simulate
from fatigue_sim.drivers import FORMS
from fatigue_sim.identification import ObjectiveConfig, ReplayObjective, minimize
from fatigue_sim.identification.base import BudgetExhausted, EvaluationCounter
from fatigue_sim.identification.baselines import compressed_terms, gauss_newton_least_squares
from fatigue_sim.identification.objective import check_bounds

CAR = VehicleParams()
TRUTH = (1.35, 0.15, 0.30)


@pytest.fixture(scope="module")
def road():
    return Road.preset("large_curvature", seed=0)


@pytest.fixture(scope="module")
def noisy(road):
    return simulate(road, CAR, DriverParams(*TRUTH, math.radians(1.0)), duration=30.0, seed=3)


@pytest.fixture(scope="module")
def correction(road):
    drv = PreviewFollowerDriver(DriverParams(*TRUTH, 0.01), CAR, form="correction", blend=0.6)
    return simulate(road, CAR, drv, duration=20.0, seed=1)


def _population(obj, n=37, seed=0):
    """Random points, the truth (t_d/dt = 30.000000000000004: the per-sample delay index), the
    box corners of the domain and a T_p on a preview-grid knot."""
    rng = np.random.default_rng(seed)
    lo, hi = obj.domain[:, 0], obj.domain[:, 1]
    b = check_bounds(None, obj)
    X = b[:, 0] + rng.random((n, 3)) * (b[:, 1] - b[:, 0])
    extra = np.array([TRUTH, lo, hi, [1.2, 0.1, 0.25], [lo[0], 0.3, 0.02], [hi[0], hi[1], lo[2]]])
    return np.ascontiguousarray(np.vstack([X, np.clip(extra, lo, hi)]))


def _reference(obj, X, *, paper, want_res):
    """The frozen kernel on the objective's prepared inputs."""
    pr = obj._prep
    P = X.shape[0]
    if paper:
        PHI, GAM, CAY, DAY, RESTART = obj._vehicle_maps
    else:
        PHI, GAM, CAY, DAY = np.zeros((1, 4, 4)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros(1)
        RESTART = np.zeros(1, dtype=np.int8)
    shape = (P, obj.n_steps) if want_res else (1, 1)
    RES, EAY, EY = np.zeros(shape), np.zeros(shape), np.zeros(shape)
    SSE = np.empty((P, 3))
    REF.replay_kernel_serial(X, pr.ROFF, pr.PT, pr.Y, pr.YD, pr.YDD, pr.DSW, pr.G, pr.T1,
                             pr.TY1, obj.dt, obj.preview.dtau, FORMS.index(obj.form), obj.blend,
                             obj._mask_est, bool(paper), RESTART, PHI, GAM, CAY, DAY,
                             bool(want_res), RES, EAY, EY, SSE)
    return SSE, RES, EAY, EY


@pytest.mark.parametrize("case", ["neural", "correction", "pooled"])
@pytest.mark.parametrize("paper", [False, True])
def test_kernel_is_bit_identical_to_the_frozen_scalar_kernel(noisy, correction, case, paper):
    recs, form, blend = {"neural": (noisy, "neural", 1.0),
                         "correction": (correction, "correction", 0.6),
                         "pooled": ([noisy, correction], "neural", 1.0)}[case]
    obj = ReplayObjective(recs, vehicle=CAR, form=form, blend=blend)
    X = _population(obj)
    for want_res, Xs in ((False, X), (True, X), (False, X[-3:]), (True, X[-3:])):
        # a full population (vector lanes over candidates) and a few points (scalar lanes)
        new = obj._run(Xs, mask=obj._mask_est, paper=paper, want_res=want_res)
        ref = _reference(obj, Xs, paper=paper, want_res=want_res)
        assert np.array_equal(new[0], ref[0])
        if want_res:
            assert np.array_equal(new[1], ref[1])
            if paper:
                assert np.array_equal(new[2], ref[2]) and np.array_equal(new[3], ref[3])
    # the public calls: a population, single points, the Jacobian's value path
    for kind in ("ml", "paper"):
        o = ReplayObjective(recs, vehicle=CAR, form=form, blend=blend,
                            config=ObjectiveConfig(kind=kind))
        S = _reference(o, X, paper=kind == "paper", want_res=False)[0]
        ref_cost = o.cost_from_sse(S)
        assert np.array_equal(o(X), ref_cost)
        assert o(X[3]) == ref_cost[3]
        assert np.array_equal(o.gauss_newton(X[:5])[0], ref_cost[:5])


def test_paper_filter_lanes_are_bit_identical_across_group_boundaries(noisy, correction):
    """J_E's vectorised filter runs candidates in groups of LANES: a population spanning two
    groups plus a remainder, on pooled records (the error state restarts at the second), gives
    the frozen kernel's sums bit for bit, serial and parallel."""
    from fatigue_sim.identification import _replay

    obj = ReplayObjective([noisy, correction], vehicle=CAR, config=ObjectiveConfig(kind="paper"))
    X = _population(obj, n=_replay.LANES + 11)
    ref = _reference(obj, X, paper=True, want_res=False)[0]
    assert np.array_equal(obj._run(X, mask=obj._mask_est, paper=True, want_res=False)[0], ref)
    for sub in (X[:4], X[:5], X[7:7 + _replay.LANES]):
        r = _reference(obj, sub, paper=True, want_res=False)[0]
        assert np.array_equal(obj._run(sub, mask=obj._mask_est, paper=True, want_res=False)[0],
                              r)


def test_repeated_rows_are_replayed_once_with_the_same_costs(noisy):
    obj = ReplayObjective(noisy, vehicle=CAR)
    X = _population(obj, n=20)[:20]  # random points inside the box
    fresh = obj(X)
    obj.n_replayed = 0
    Y = np.vstack([X[:7], X[:7], X[3:4].repeat(5, axis=0), X[12:]])  # a later "generation"
    got = obj(Y)
    assert obj.n_replayed == 0  # every row was in the previous call
    ref = np.concatenate([fresh[:7], fresh[:7], fresh[3:4].repeat(5), fresh[12:]])
    assert np.array_equal(got, ref)
    Z = Y + 1e-9
    obj.n_replayed = 0
    obj(Z)
    assert obj.n_replayed == len(np.unique(Z, axis=0))


def _reference_objective(obj):
    """obj's cost through the frozen kernel (no memo, no new code)."""
    def f(X):
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=float)
        return obj.cost_from_sse(_reference(obj, X, paper=obj.kind == "paper",
                                             want_res=False)[0])
    return f


@pytest.mark.parametrize("kind", ["ml", "paper"])
def test_rcqga_takes_the_same_decisions_as_with_the_old_kernel(noisy, kind):
    obj = ReplayObjective(noisy, vehicle=CAR, config=ObjectiveConfig(kind=kind))
    b = check_bounds(None, obj)
    for seed in (0, 7):
        new = minimize(obj, b, "rcqga", rng=seed, gen_max=30)
        ref = minimize(_reference_objective(obj), b, "rcqga", rng=seed, gen_max=30)
        assert np.array_equal(new.x, ref.x) and new.fun == ref.fun and new.nfev == ref.nfev
        assert np.array_equal(new.history["best_per_eval"], ref.history["best_per_eval"])


def _central(f, x, h):
    cols = []
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("kind", ["ml", "paper"])
@pytest.mark.parametrize("case", ["neural", "correction"])
def test_forward_mode_jacobian_matches_central_differences(noisy, correction, kind, case):
    rec, form, blend = (noisy, "neural", 1.0) if case == "neural" else (correction,
                                                                         "correction", 0.6)
    obj = ReplayObjective(rec, vehicle=CAR, form=form, blend=blend,
                          config=ObjectiveConfig(kind=kind))
    # T_p off the preview knots (Catmull-Rom is C¹, not C², at a knot), t_d/dt non-integer
    for x in (np.array([0.93, 0.3, 0.123]), np.array([1.37, 0.12, 0.2934])):
        R, J = obj.jacobian(x)
        assert np.array_equal(R, obj.residuals(x))
        for j in range(3):
            # the truncation error shrinks as h² until rounding: compare at two steps
            e1 = np.linalg.norm(J[:, j] - _central(obj.residuals, x, 1e-5)[:, j])
            e2 = np.linalg.norm(J[:, j] - _central(obj.residuals, x, 1e-6)[:, j])
            scale = np.linalg.norm(J[:, j])
            assert min(e1, e2) <= 1e-7 * scale, (x, j, e1 / scale, e2 / scale)
        f, g, A = obj.gauss_newton(x[None])
        assert f[0] == obj(x)
        assert np.allclose(g[0], J.T @ R, rtol=1e-10, atol=0)
        assert np.allclose(A[0], J.T @ J, rtol=1e-10, atol=0)
    rr, Jr = obj.raw_jacobian(x)
    rss, g, A = obj.normal_equations(x)
    assert rss[0] == obj.sse(x, paper=False)[0, 0]
    assert np.allclose(g[0], Jr.T @ rr, rtol=1e-10) and np.allclose(A[0], Jr.T @ Jr, rtol=1e-10)


def test_compressed_terms_reproduce_the_normal_equations():
    rng = np.random.default_rng(1)
    for rank in (3, 2):
        J = rng.standard_normal((200, 3))
        if rank == 2:
            J[:, 2] = J[:, 0] - 2 * J[:, 1]
        r = rng.standard_normal(200)
        rt, Jt = compressed_terms(float(r @ r), J.T @ r, J.T @ J)
        assert Jt.shape == (4, 3) and rt.shape == (4,)
        assert np.allclose(Jt.T @ Jt, J.T @ J, rtol=1e-12, atol=1e-10)
        assert np.allclose(Jt.T @ rt, J.T @ r, rtol=1e-10, atol=1e-9)
        assert rt @ rt == pytest.approx(r @ r, rel=1e-12)
        # the same trust-region subproblem: ‖J̃p + r̃‖² = ‖Jp + r‖² for any p
        p = rng.standard_normal(3)
        assert np.sum((Jt @ p + rt) ** 2) == pytest.approx(np.sum((J @ p + r) ** 2), rel=1e-10)


def test_compressed_least_squares_takes_scipys_steps():
    """On a small nonlinear problem the compressed trf run follows the full one."""
    t = np.linspace(0, 3, 300)
    y = 2.0 * np.exp(-1.3 * t) + 0.5 * np.sin(2.1 * t) + 0.01 * np.cos(17 * t)

    def res(x):
        return x[0] * np.exp(-x[1] * t) + 0.5 * np.sin(x[2] * t) - y

    def jac(x):
        return np.stack([np.exp(-x[1] * t), -x[0] * t * np.exp(-x[1] * t),
                         0.5 * t * np.cos(x[2] * t)], axis=1)

    def terms(x):
        r, J = res(x), jac(x)
        return float(r @ r), J.T @ r, J.T @ J

    lo, hi = np.array([0.0, 0.0, 1.0]), np.array([5.0, 5.0, 3.0])
    x0 = np.array([1.0, 0.5, 1.5])
    full = scipy.optimize.least_squares(res, x0, jac=jac, bounds=(lo, hi), method="trf",
                                        x_scale=hi - lo, ftol=1e-12, xtol=1e-12, gtol=1e-12)
    comp = gauss_newton_least_squares(terms, x0, lo, hi, ftol=1e-12, xtol=1e-12, gtol=1e-12)
    assert np.allclose(comp.x, full.x, rtol=1e-8, atol=1e-10)
    assert abs(comp.nfev - full.nfev) <= 2
    assert 2 * comp.cost == pytest.approx(2 * full.cost, rel=1e-10)


def test_counter_counts_gauss_newton_calls_as_one_plus_d_evaluations(noisy):
    obj = ReplayObjective(noisy, vehicle=CAR)
    c = EvaluationCounter(obj, 9, residuals=obj.residuals, gauss_newton=obj.gauss_newton)
    f, g, A = c.gauss_newton(np.array([[1.2, 0.1, 0.25], [1.3, 0.1, 0.25]]))
    assert c.n_evals == 8 and f.shape == (2,) and g.shape == (2, 3) and A.shape == (2, 3, 3)
    assert c.best_f == min(f)
    with pytest.raises(BudgetExhausted):
        c.gauss_newton(np.array([[1.2, 0.1, 0.25]]))
    assert c.n_evals == 8


def test_compressed_lsq_on_the_replay_follows_scipy_on_the_full_residuals(road):
    """One least-squares run on the replay: scipy's trf on the full residual vector with the
    forward-mode Jacobian, and on the compressed problem, take the same path."""
    rec = simulate(road, CAR, DriverParams(*TRUTH, math.radians(1.0)), duration=15.0, seed=4)
    obj = ReplayObjective(rec, vehicle=CAR)
    b = check_bounds(None, obj)
    lo, hi = b[:, 0], b[:, 1]
    x0 = np.array([1.0, 0.25, 0.45])
    full = scipy.optimize.least_squares(lambda x: obj.jacobian(x)[0], x0,
                                        jac=lambda x: obj.jacobian(x)[1], bounds=(lo, hi),
                                        method="trf", x_scale=hi - lo, ftol=1e-12, xtol=1e-12,
                                        gtol=1e-12)

    def terms(x):
        f, g, A = obj.gauss_newton(x[None])
        return float(f[0]), g[0], A[0]

    comp = gauss_newton_least_squares(terms, x0, lo, hi, ftol=1e-12, xtol=1e-12, gtol=1e-12)
    assert np.allclose(comp.x, full.x, rtol=1e-7, atol=1e-9)
    assert 2 * comp.cost == pytest.approx(2 * full.cost, rel=1e-10)
    assert abs(comp.nfev - full.nfev) <= 2


@pytest.mark.parametrize("kind", ["ml", "paper"])
def test_independent_populations_of_several_records_in_one_call(noisy, road, kind):
    """costs_by_record: one population per record, each on its own record (not pooled)."""
    other = simulate(road, CAR, DriverParams(1.1, 0.2, 0.25, math.radians(0.8)), duration=20.0,
                     seed=9)
    cfg = ObjectiveConfig(kind=kind)
    both = ReplayObjective([noisy, other], vehicle=CAR, config=cfg)
    X = np.stack([_population(both, n=9, seed=1), _population(both, n=9, seed=2)])
    got = both.costs_by_record(X)
    for r, rec in enumerate((noisy, other)):
        alone = ReplayObjective(rec, vehicle=CAR, config=cfg)
        assert np.array_equal(got[r], alone(X[r]))
    with pytest.raises(ValueError, match="one population per record"):
        both.costs_by_record(X[0])


def test_results_do_not_depend_on_the_thread_count(noisy):
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one numba thread available")
    X = _population(ReplayObjective(noisy, vehicle=CAR), n=30)
    n0 = numba.get_num_threads()
    try:
        for kind in ("ml", "paper"):
            obj = ReplayObjective(noisy, vehicle=CAR, config=ObjectiveConfig(kind=kind))
            out = []
            for nt in (1, 2):
                numba.set_num_threads(nt)
                out.append((obj.sse(X), *obj.gauss_newton(X[:9])))
            assert all(np.array_equal(a, b) for a, b in zip(*out))
    finally:
        numba.set_num_threads(n0)


def test_the_population_path_checks_the_domain_and_any_layout(noisy):
    """The memo's compiled path refuses points outside the domain (or NaN) with the same
    messages as a single point, takes any array layout, and a refused call leaves the memo."""
    obj = ReplayObjective(noisy, vehicle=CAR)
    X = _population(obj, n=20)[:20]
    costs = obj(X)
    F = np.asfortranarray(X)
    assert np.array_equal(obj(F), costs)
    strided = np.vstack([X, X])[::2]  # rows 0, 2, ..., 18 of X, twice
    assert np.array_equal(obj(strided), np.concatenate([costs[::2], costs[::2]]))
    assert np.array_equal(obj(X), costs)
    for value, message in ((obj.domain[1, 1] + 0.1, "Th must be in"),
                           (np.nan, "must be finite")):
        bad = X.copy()
        bad[5, 1] = value
        with pytest.raises(ValueError, match=message):
            obj(bad)
    obj.n_replayed = 0
    assert np.array_equal(obj(X), costs) and obj.n_replayed == 0
