"""Issue 13, round 4: the lean paths of the CMA-ES/ML pipeline give pycma's and the old
code's numbers bit for bit."""

from __future__ import annotations

import cma
import numpy as np
import pytest

from fatigue_sim.identification.baselines import _lean_repair, _LeanBoxRepair


def _es(bounds: list, dim: int = 3) -> cma.CMAEvolutionStrategy:
    b = np.broadcast_to(np.asarray(bounds, dtype=float).T, (dim, 2))
    return cma.CMAEvolutionStrategy(b.mean(axis=1), 0.25,
                                    {"bounds": bounds, "verbose": -9, "seed": 1})


@pytest.mark.parametrize("bounds", [[0.0, 1.0], [[-2.0, 0.0, 3.0], [5.0, 0.1, 3.5]]])
def test_lean_repair_is_pycmas_bit_for_bit(bounds: list) -> None:
    es = _es(bounds)
    orig = es.boundary_handler.repair
    lean = _LeanBoxRepair(es.boundary_handler, 3)
    assert lean._n == 3
    rng = np.random.default_rng(7)
    # every branch: far outside (periodic shift), reflections, both margins, inside, exact
    # bounds, huge values, signed zeros
    X = np.concatenate([rng.normal(0.5, s, (4000, 3)) for s in (0.05, 0.3, 1.0, 10.0, 1e6)])
    X = np.concatenate([X, np.array([[0.0, 1.0, -0.0], [0.05, 0.95, 1.05], [-0.05, 1.1, -1.6],
                                     [np.nextafter(0.05, 1), np.nextafter(0.95, 0), 0.5]])])
    n_changed = 0
    calls = []
    lean._orig = lambda *a: calls.append(a) or orig(*a)  # counts the fall-backs
    for x in X:
        a = np.asarray(orig(x.copy()))
        b = lean(x.copy())
        assert a.tobytes() == b.tobytes(), (x, a, b)
        assert b.dtype == np.float64 and b.shape == (3,)
        n_changed += not np.array_equal(b, x)
    assert n_changed > 1000  # the margins and reflections were exercised
    assert not calls  # every one on the lean path
    # unchanged → the same object (as pycma), changed → a new array; x never modified
    x = np.array([0.5, 0.5, 0.5]) if bounds == [0.0, 1.0] else np.array([1.0, 0.05, 3.25])
    assert lean(x) is x
    y = np.array([1.2, -0.3, 0.5])
    y0 = y.copy()
    assert lean(y) is not y and np.array_equal(y, y0)
    # other inputs go to pycma's method
    assert np.asarray(lean([0.2, 1.3, -0.1])).tolist() == np.asarray(
        orig([0.2, 1.3, -0.1])).tolist()


def test_lean_repair_installed_only_on_the_box_transform() -> None:
    es = _es([0.0, 1.0])
    _lean_repair(es)
    assert isinstance(es.boundary_handler.repair, _LeanBoxRepair)
    assert es.boundary_handler.repair._n == 3
    es2 = cma.CMAEvolutionStrategy(np.full(3, 0.5), 0.25, {"verbose": -9, "seed": 1})
    before = es2.boundary_handler.repair
    _lean_repair(es2)  # no bounds: BoundNone, left alone
    assert es2.boundary_handler.repair == before


def test_cma_run_identical_with_lean_repair() -> None:
    """A whole pycma run (ask/tell, restarts' stop dicts) with and without the lean repair."""
    def run(lean: bool) -> tuple:
        rng = np.random.default_rng(3)
        es = cma.CMAEvolutionStrategy(np.array([0.02, 0.97, 0.5]), 0.4,
                                      {"bounds": [0.0, 1.0], "popsize": 7, "verbose": -9,
                                       "seed": np.nan, "maxfevals": 3000,
                                       "randn": lambda *s: rng.standard_normal(s)})
        if lean:
            _lean_repair(es)
        xs = []
        while not es.stop():
            Z = es.ask()
            Z2 = np.asarray(Z)
            f = ((Z2 - np.array([0.0, 1.0, 0.3])) ** 2 @ np.array([1.0, 30.0, 0.1])).tolist()
            es.tell(Z, f)
            xs.append(Z2.tobytes())
        return xs, dict(es.stop()), es.mean.tobytes(), es.sigma

    assert run(True) == run(False)


def _compressed_terms_general(f: float, g: np.ndarray, A: np.ndarray) -> tuple:
    """compressed_terms as it was before its full-rank shortcut (the masked general path)."""
    import math

    lam, V = np.linalg.eigh(0.5 * (A + A.T))
    tiny = max(float(lam[-1]), 0.0) * 1e-15
    pos = lam > tiny
    rt = np.zeros(g.size + 1)
    Jt = np.zeros((g.size + 1, g.size))
    s = np.sqrt(np.where(pos, lam, 0.0))
    Jt[:-1] = s[:, None] * V.T
    y = np.where(pos, (V.T @ g) / np.where(pos, s, 1.0), 0.0)
    rt[:-1] = y
    rt[-1] = math.sqrt(max(f - float(y @ y), 0.0))
    return rt, Jt


def test_compressed_terms_full_rank_shortcut_is_bit_identical() -> None:
    from fatigue_sim.identification.baselines import compressed_terms

    rng = np.random.default_rng(11)
    n_full = 0
    for k in range(3000):
        m = 3 if k % 3 else 2  # full rank, and rank-deficient (J with 2 rows)
        J = rng.normal(size=(m, 3)) * 10.0 ** rng.uniform(-6, 6, size=3)
        r = rng.normal(size=m)
        A, g = J.T @ J, J.T @ r
        f = float(r @ r) * (1.0 + rng.random())  # ‖r‖² ≥ ‖r̃‖² (more residuals)
        a, b = compressed_terms(f, g, A), _compressed_terms_general(f, g, A)
        assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes()
        n_full += bool(np.linalg.eigvalsh(0.5 * (A + A.T))[0]
                       > max(np.linalg.eigvalsh(A)[-1], 0) * 1e-15)
    assert 1000 < n_full < 3000  # both paths taken


def test_terms_point_is_gauss_newton_of_one_point() -> None:
    import math

    from fatigue_sim import DriverParams, Road, VehicleParams, simulate
    from fatigue_sim.identification import ReplayObjective
    from fatigue_sim.identification import uncertainty as UN

    car = VehicleParams()
    rec = simulate(Road.preset("large_curvature", seed=0), car,
                   DriverParams(1.35, 0.15, 0.30, math.radians(1.0)), duration=10.0, seed=5)
    obj = ReplayObjective(rec, vehicle=car)
    a, b = UN.interval_counter(obj), UN.interval_counter(obj)
    pts = [np.array([1.2, 0.1, 0.25]), np.array([1.35, 0.15, 0.30]), np.array([1.2, 0.1, 0.25])]
    for x in pts:
        f, g, A = a.terms_point(x)
        F, G, AA = b.gauss_newton(x[None, :])
        assert f == F[0] and g.tobytes() == G[0].tobytes() and A.tobytes() == AA[0].tobytes()
        assert not g.flags.writeable and not A.flags.writeable  # the stored arrays
        with pytest.raises(ValueError):
            g[0] = 0.0
    for attr in ("n_evals", "n_batches", "n_replayed", "best_f"):
        assert getattr(a, attr) == getattr(b, attr)
    assert a.best_x.tobytes() == b.best_x.tobytes() and a.n_replayed == 2
    # the generic counter's fall-back gives the same numbers
    plain = UN._terms_point(UN.EvaluationCounter(
        lambda X: obj.sse(X, paper=False)[:, 0], UN._UNLIMITED, residuals=obj.raw_residuals,
        gauss_newton=obj.normal_equations, keep_history=False))
    f2, g2, A2 = plain(pts[0])
    f, g, A = a.terms_point(pts[0])
    assert f2 == f and g2.tobytes() == g.tobytes() and A2.tobytes() == A.tobytes()


def test_lean_repair_verdict_cached_and_mismatch_not_installed(monkeypatch) -> None:
    from fatigue_sim.identification import baselines as BL

    monkeypatch.setattr(BL, "_REPAIR_VERIFIED", {})
    bounds = [[-2.0, 0.0, 3.0], [5.0, 0.1, 3.5]]
    es = _es(bounds)
    _lean_repair(es)  # probed on the box's own scale
    assert isinstance(es.boundary_handler.repair, _LeanBoxRepair)
    assert list(BL._REPAIR_VERIFIED.values()) == [True]
    es2 = _es(bounds)
    _lean_repair(es2)  # the cached verdict
    assert isinstance(es2.boundary_handler.repair, _LeanBoxRepair)
    # a lean version that disagrees with pycma anywhere is never installed
    monkeypatch.setattr(BL, "_REPAIR_VERIFIED", {})
    monkeypatch.setattr(_LeanBoxRepair, "__call__",
                        lambda self, x, copy_if_changed=True: np.asarray(x) + 1e-12)
    es3 = _es([0.0, 1.0])
    orig = es3.boundary_handler.repair
    _lean_repair(es3)
    assert es3.boundary_handler.repair == orig
    assert list(BL._REPAIR_VERIFIED.values()) == [False]
    es4 = _es([0.0, 1.0])
    _lean_repair(es4)
    assert not isinstance(es4.boundary_handler.repair, _LeanBoxRepair)


def test_cmaes_ignores_a_signals_file_and_warns_nothing(tmp_path, monkeypatch) -> None:
    """pycma's default would read ./cma_signals.in in every stop(): a stray file must not
    change the identification, and the option that switches it off warns nothing."""
    import warnings

    from fatigue_sim.identification.base import minimize

    def run() -> tuple:
        res = minimize(lambda X: ((X - 0.3) ** 2).sum(axis=1), np.array([[0.0, 1.0]] * 3),
                       method="cmaes", budget=600, rng=4)
        return res.x.tobytes(), res.nfev, res.fun

    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        clean = run()
    (tmp_path / "cma_signals.in").write_text("{'tolx': 0.5, 'maxfevals': 20}\n")
    assert run() == clean
