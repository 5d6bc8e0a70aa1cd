"""The single-point Jacobian kernel (issue 13, round 4: ``_replay.jacobian_point_kernel``).

``ReplayObjective.normal_equations_point`` runs a kernel of its own for one point and the δ_sw
channel; it must give the general kernel's numbers bit for bit on each of its paths: constant
and varying speed (gains hoisted or not), the three delay paths (shifted, exact integer t_d/dt,
near-integer general index), unit and fractional cost weights, both driver forms and pooled
records. The gradient is also checked against central differences of the RSS (independent of
either kernel).
"""

import math

import numpy as np
import pytest

from fatigue_sim import DriverParams, Road, VehicleParams, simulate
from fatigue_sim.identification import ReplayObjective, _replay
from fatigue_sim.identification.objective import ObjectiveConfig, check_bounds

CAR = VehicleParams()
DT = 0.01


def _integer_delays():
    """t_d values with t_d/dt an exact integer (the exact-integer delay path)."""
    out = [k * DT for k in range(5, 70) if (k * DT) / DT == math.ceil((k * DT) / DT)]
    assert len(out) >= 3
    return out[:3]


def _points(obj, n=10, seed=1):
    b = check_bounds(None, obj)
    rng = np.random.default_rng(seed)
    X = b[:, 0] + rng.random((n, 3)) * (b[:, 1] - b[:, 0])
    extra = [[1.2, 0.1, td] for td in _integer_delays()]
    extra += [[1.3, 0.12, 0.25], [1.35, 0.15, 0.30],  # t_d/dt at or within 1e-9 of an integer
              [1.1, 0.2, 0.2 + 3e-10],  # near-integer, not exact: the general index
              [b[0, 0], b[1, 0], b[2, 0]], [b[0, 1], b[1, 1], b[2, 1]],  # box corners
              [1.2, 0.03, 0.05]]  # the shortest T_h + t_d
    return np.vstack([X, extra])


def _check(obj, X):
    ref_f, ref_g, ref_A = obj.normal_equations(X)
    for i, x in enumerate(X):
        f, g, A = obj.normal_equations_point(x)
        assert np.float64(f).tobytes() == ref_f[i].tobytes(), x
        assert g.tobytes() == ref_g[i].tobytes(), x
        assert A.tobytes() == ref_A[i].tobytes(), x
        assert f == obj.sse(x[None, :], paper=False)[0, 0]


@pytest.fixture(scope="module")
def road():
    return Road.preset("large_curvature", seed=2)


@pytest.fixture(scope="module")
def rec_const(road):
    return simulate(road, CAR, DriverParams(1.35, 0.15, 0.30, math.radians(1.0)), speed=11.0,
                    duration=15.0, seed=3)


@pytest.fixture(scope="module")
def rec_vary(road):
    t = np.arange(1501) * DT
    u = 14.0 + 4.0 * np.sin(2 * np.pi * t / 9.0)  # speed changes every sample: no hoisting
    return simulate(road, CAR, DriverParams(1.3, 0.12, 0.25, math.radians(1.0)), speed=u,
                    duration=15.0, seed=4)


def _flags(obj):
    return obj._jacobian_point_args()[5]


def test_constant_speed_neural(rec_const):
    obj = ReplayObjective(rec_const, vehicle=CAR)
    fl = _flags(obj)
    assert fl.size == -(-obj.n_steps // _replay.BLOCK)
    assert np.all(fl & _replay.F_UNIFORM)  # the gains are hoisted in every block
    assert not fl[0] & _replay.F_UNIT and np.any(fl & _replay.F_UNIT)  # the 2-s warm-up
    _check(obj, _points(obj))


def test_varying_speed_and_fractional_weights(rec_vary):
    # min_speed inside the speed range: zero weights inside blocks; a holdout
    obj = ReplayObjective(rec_vary, vehicle=CAR,
                          config=ObjectiveConfig(kind="ml", min_speed=12.0, holdout=0.2))
    assert 0 < obj._mask_est[0].sum() < obj._mask_est.shape[1]
    assert not np.any(_flags(obj) & _replay.F_UNIFORM)
    _check(obj, _points(obj, seed=2))


def test_correction_form(rec_const, rec_vary):
    for rec in (rec_const, rec_vary):
        obj = ReplayObjective(rec, vehicle=CAR, form="correction", blend=0.7)
        _check(obj, _points(obj, n=6, seed=3))


def test_pooled_records(road, rec_const, rec_vary):
    rec_road = simulate(road, CAR, DriverParams(1.2, 0.1, 0.2, 0.01), duration=12.0, seed=6)
    obj = ReplayObjective([rec_const, rec_vary, rec_road], vehicle=CAR)
    assert obj.n_records == 3
    _check(obj, _points(obj, n=6, seed=4))


def test_repeated_calls_and_threads_do_not_interfere(rec_const):
    """Workspaces are kept per thread and between calls: a call's result does not depend on the
    previous call (long then short delay: the history is re-zeroed)."""
    import threading

    obj = ReplayObjective(rec_const, vehicle=CAR)
    X = _points(obj, n=4, seed=5)
    first = [obj.normal_equations_point(x) for x in X]
    again = [obj.normal_equations_point(x) for x in X[::-1]][::-1]
    for (f1, g1, A1), (f2, g2, A2) in zip(first, again):
        assert f1 == f2 and g1.tobytes() == g2.tobytes() and A1.tobytes() == A2.tobytes()
    out = {}

    def run():
        out[threading.get_ident()] = [obj.normal_equations_point(x) for x in X]

    ts = [threading.Thread(target=run) for _ in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for res in out.values():
        for (f1, g1, A1), (f2, g2, A2) in zip(first, res):
            assert f1 == f2 and g1.tobytes() == g2.tobytes() and A1.tobytes() == A2.tobytes()


def test_gradient_matches_central_differences(rec_const):
    """g = Jᵀr = ½ ∇RSS, checked by central differences of the replayed RSS."""
    obj = ReplayObjective(rec_const, vehicle=CAR)
    x = np.array([1.3, 0.13, 0.273])
    f, g, A = obj.normal_equations_point(x)
    assert np.all(np.isfinite(A)) and np.allclose(A, A.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(A) >= -1e-12 * np.abs(A).max())
    for c in range(3):
        h = 1e-6
        xp, xm = x.copy(), x.copy()
        xp[c] += h
        xm[c] -= h
        fd = (obj.normal_equations_point(xp)[0] - obj.normal_equations_point(xm)[0]) / (4 * h)
        assert fd == pytest.approx(g[c], rel=1e-5, abs=1e-9 * f)


def test_workspace_width_covers_the_domain(rec_const):
    obj = ReplayObjective(rec_const, vehicle=CAR)
    call = obj._jacobian_point_args()
    d_max = float(obj._dom_hi[2]) / obj.dt
    assert call[7].shape == (_replay.N_POINT_WS, _replay.point_workspace_width(
        float(obj._dom_hi[2]), obj.dt))
    assert call[7].shape[1] >= int(math.ceil(d_max)) + 4 + _replay.BLOCK
    x = np.array([1.2, 0.1, float(obj.domain[2, 1])])  # the longest delay
    f, g, A = obj.normal_equations_point(x)
    rf, rg, rA = obj.normal_equations(x[None, :])
    assert f == rf[0] and g.tobytes() == rg[0].tobytes() and A.tobytes() == rA[0].tobytes()
