"""The 2-DOF car against python-control, scipy's ODE solver and the paper's formulas."""

import math

import control
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fatigue_sim import VehicleParams, vehicle_variants
from fatigue_sim.vehicle import integrate, vehicle_variant

SPEEDS = [5.0, 8.0, 12.0, 20.0, 30.0, 40.0]


@pytest.mark.parametrize("veh", vehicle_variants(), ids=lambda v: v.name)
@pytest.mark.parametrize("u", SPEEDS)
def test_tf_matches_state_space(veh, u):
    # python-control derives a_y/delta_sw from the state-space matrices of the equations of motion
    ss = veh.state_space(u)
    g = control.ss2tf(ss[0, 0])
    num = np.asarray(g.num[0][0], float)
    den = np.asarray(g.den[0][0], float)
    num, den = num / den[-1], den / den[-1]
    G, T1, T2, Ty1, Ty2 = veh.tf(u)
    np.testing.assert_allclose(den, [T2, T1, 1.0], rtol=1e-9)
    np.testing.assert_allclose(num, [G * Ty2, G * Ty1, G], rtol=1e-9)


def test_paper_numbers_of_the_default_car():
    veh = VehicleParams()
    G, T1, T2, Ty1, Ty2 = veh.tf(20.0)
    assert veh.stability_factor == pytest.approx(2.04e-3, rel=2e-3)
    assert G == pytest.approx(5.29, abs=0.01)
    assert T1 == pytest.approx(0.215, abs=0.001)
    assert T2 == pytest.approx(0.0194, abs=0.0001)
    assert Ty1 == pytest.approx(0.075)
    assert Ty2 == pytest.approx(0.0107, abs=0.0001)
    # steady-state gain: G_ay = u^2 / (i l (1 + K u^2)) (paper eq. 13 with the steering ratio)
    assert G == pytest.approx(400 / (16 * 2.6 * (1 + veh.stability_factor * 400)), rel=1e-12)


def test_variant_table():
    expected_K = [2.04e-3, 2.61e-3, 1.48e-3, 2.55e-3, 1.70e-3, 2.84e-3, 1.73e-3, 2.31e-3,
                  1.70e-3, 2.04e-3, 2.04e-3, 2.04e-3, 2.04e-3, 8.1e-4]
    variants = vehicle_variants()
    assert len(variants) == 14
    for v, K in zip(variants, expected_K):
        assert v.stability_factor == pytest.approx(K, rel=0.01), v.name
        assert v.l == pytest.approx(2.6) and v.m == 1500
    assert vehicle_variant("ratio_quick").i == 14
    assert vehicle_variant(13).name == "combined_least_stable"
    with pytest.raises(ValueError, match="vehicle variant"):
        vehicle_variant("nope")
    # steering ratio cancels in G_ay * i
    G0 = vehicle_variant("default").tf(20.0).G_ay * 16
    assert vehicle_variant("ratio_slow").tf(20.0).G_ay * 18 == pytest.approx(G0)


@pytest.mark.parametrize("u", [8.0, 20.0, 35.0])
def test_step_response_matches_simulator(u):
    veh = VehicleParams()
    n, dt, step = 400, 0.01, np.radians(10.0)
    resp = integrate(veh, np.full(n, step), u, dt)
    t = np.arange(n + 1) * dt
    ref = control.step_response(veh.lateral_accel_tf(u) * step, t).outputs
    assert np.max(np.abs(ref - resp.a_y)) <= 1e-9 * np.max(np.abs(ref))


def _continuous_model(veh, u_of_t, dsw_of_t):
    p = veh

    def rhs(t, x):
        _X, _Y, psi, v, r = x
        u = u_of_t(t)
        d = dsw_of_t(t) / p.i
        vdot = ((p.k1 + p.k2) * v / u + (p.a * p.k1 - p.b * p.k2) * r / u - p.k1 * d) / p.m - u * r
        rdot = ((p.a * p.k1 - p.b * p.k2) * v / u + (p.a**2 * p.k1 + p.b**2 * p.k2) * r / u
                - p.a * p.k1 * d) / p.Iz
        return [u * np.cos(psi) - v * np.sin(psi), u * np.sin(psi) + v * np.cos(psi), r, vdot, rdot]

    return rhs


def test_varying_speed_matches_continuous_model():
    """Speed varying per step: <= 1e-4 relative error against scipy's solution of the ODEs."""
    veh = vehicle_variant("combined_least_stable")
    dt, n = 0.01, 1500
    t = np.arange(n + 1) * dt
    u = 10.0 + 1.5 * t  # 10 -> 32.5 m/s at 1.5 m/s^2
    k = np.arange(n)
    dsw = np.radians(20.0) * np.sin(2 * np.pi * 0.3 * k * dt)  # held on each step
    resp = integrate(veh, dsw, u, dt)
    sol = solve_ivp(_continuous_model(veh, lambda tt: 10.0 + 1.5 * tt,
                                      lambda tt: dsw[min(int(tt / dt + 1e-9), n - 1)]),
                    (0, t[-1]), np.zeros(5), t_eval=t, rtol=1e-11, atol=1e-12, max_step=dt / 4)
    for idx, name in enumerate(["X", "Y", "psi", "v", "r"]):
        ours = getattr(resp, name)
        scale = np.max(np.abs(sol.y[idx]))
        assert np.max(np.abs(ours - sol.y[idx])) <= 1e-4 * scale, name


def test_batched_rows_differ_per_vehicle_and_speed():
    vs = [vehicle_variant(0), vehicle_variant(13)]
    dsw = np.radians(5.0) * np.ones((2, 200))
    resp = integrate(vs, dsw, np.array([[15.0] * 201, [25.0] * 201]), 0.01)
    for b, (v, u) in enumerate(zip(vs, (15.0, 25.0))):
        one = integrate(v, dsw[b], u, 0.01)
        np.testing.assert_array_equal(one.r, resp.r[b])


def test_oversteer_and_bad_parameters():
    over = VehicleParams(a=1.6, b=1.0, k1=-90000.0, k2=-60000.0, name="over")
    assert over.stability_factor < 0
    uc = over.critical_speed
    assert np.isfinite(uc) and 10 < uc < 60
    with pytest.raises(ValueError, match="critical speed"):
        integrate(over, np.zeros(10), uc + 1.0, 0.01)
    integrate(over, np.zeros(10), 0.9 * uc, 0.01)
    with pytest.raises(ValueError, match="VehicleParams.k1"):
        VehicleParams(k1=70000.0)
    with pytest.raises(ValueError, match="VehicleParams.m"):
        VehicleParams(m=float("nan"))
    with pytest.raises(ValueError, match="speed"):
        integrate(VehicleParams(), np.zeros(10), 0.5, 0.01)
    with pytest.raises(ValueError, match="delta_sw"):
        integrate(VehicleParams(), np.array([0.0, np.inf]), 10.0, 0.01)
    with pytest.raises(ValueError, match="u"):
        VehicleParams().tf(0.2)


def test_exact_step_matrices_against_scipy_expm():
    """The closed-form 2x2 exponential (and its Taylor fallback) against scipy.linalg.expm."""
    import scipy.linalg

    from fatigue_sim import _kernels as K

    over = VehicleParams(a=1.6, b=1.0, k1=-90000.0, k2=-60000.0, name="over")
    worst = 0.0
    for veh in (*vehicle_variants(), over):
        p = veh.packed()
        speeds = np.concatenate([np.linspace(1.0, 60.0, 40), over.critical_speed * np.array(
            [0.9, 0.999, 0.99999])])
        for u in speeds[speeds < veh.critical_speed]:
            a11, a12, a21, a22, _, _ = K.vehicle_A(p, u)
            A = np.array([[a11, a12], [a21, a22]])
            for h in (0.005, 0.05):
                M = np.zeros((4, 4))
                M[:2, :2], M[:2, 2:] = A * h, np.eye(2) * h
                ref = scipy.linalg.expm(M)
                for fn in (K.expm_phi1_2x2, K.expm_phi1_taylor):
                    r = np.array(fn(a11, a12, a21, a22, h))
                    E, F = r[:4].reshape(2, 2), r[4:].reshape(2, 2)
                    err = max(np.abs(E - ref[:2, :2]).max() / np.abs(ref[:2, :2]).max(),
                              np.abs(F - ref[:2, 2:] / h).max() / np.abs(ref[:2, 2:] / h).max())
                    worst = max(worst, err)
    assert worst < 1e-12


def test_carried_heading_cosines_stay_exact():
    """vehicle_advance rotates (cos psi, sin psi) by each step's heading change."""
    from fatigue_sim import _kernels as K

    p = VehicleParams().packed()
    E = K.half_step_map(p, 20.0, 0.01)
    X = Y = psi = v = r = 0.0
    c, s = 1.0, 0.0
    for k in range(100_000):
        dsw = 0.3 * math.sin(2 * math.pi * 0.2 * k * 0.01) + (0.6 if (k // 20000) % 2 else 0.0)
        X, Y, psi, c, s, v, r = K.vehicle_advance(E, X, Y, psi, c, s, v, r, dsw, 20.0, 20.0, 0.01)
    assert abs(psi) > 10.0  # many turns
    # psi's own running sum rounds by ~ulp(psi) per step (a 1e-12 random walk after 1e5 steps
    # at |psi| ~ 60 rad); the carried cosines must agree with it to that level
    assert abs(c - math.cos(psi)) < 1e-11 and abs(s - math.sin(psi)) < 1e-11
    assert abs(c * c + s * s - 1.0) < 1e-13
