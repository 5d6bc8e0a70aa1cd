"""Plausibility check of the 2-DOF car on real data (comma2k19, Toyota RAV4, 60 s of highway).

The measured CAN steering-wheel angle and speed drive the simulator's own integrator
(`fatigue_sim.vehicle.integrate`); its yaw rate and lateral acceleration are compared with the
phone IMU. Two cases: the default car as is, and the car with (k1, k2) and the sensor offsets
fitted by least squares on the yaw rate (m, Iz, a, b held at RAV4-like values and the steering
ratio at 16: scaling m, Iz, k1, k2 together leaves every coefficient unchanged, and at this nearly
constant speed the ratio and the understeer trade off, since only i (1 + K u²) is seen). Both
signals are low-pass filtered at 1 Hz (zero phase) first: the IMU is raw and the excitation small,
so treat this as a plausibility check, not an identification.

    .venv/bin/python scripts/check_realdata.py [--csv PATH]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import scipy.optimize
import scipy.signal

from fatigue_sim.vehicle import VehicleParams, integrate

DEFAULT_CSV = (Path(__file__).resolve().parents[2] / "shared" / "realdata" / "comma2k19-example"
               / "segment40_100hz.csv")


def vaf(meas: np.ndarray, model: np.ndarray) -> float:
    """Variance accounted for [%]."""
    return 100.0 * (1.0 - np.var(meas - model) / np.var(meas))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", default=str(DEFAULT_CSV))
    args = ap.parse_args()
    data = np.genfromtxt(args.csv, delimiter=",", names=True)
    t = data["t_s"]
    dt = float(np.median(np.diff(t)))
    u = data["speed_mps"]
    dsw = np.radians(data["steering_wheel_angle_deg"])
    sos = scipy.signal.butter(2, 1.0, fs=1 / dt, output="sos")
    r_meas = scipy.signal.sosfiltfilt(sos, data["yaw_rate_radps"])
    ay_meas = scipy.signal.sosfiltfilt(sos, data["ay_mps2"])

    def run(veh: VehicleParams, d0: float) -> tuple[np.ndarray, np.ndarray]:
        resp = integrate(veh, dsw[:-1] - d0, u, dt)
        return resp.r, resp.a_y

    base = VehicleParams(m=1700.0, Iz=2900.0, a=1.15, b=1.51, name="RAV4-like default")

    def residual(x: np.ndarray) -> np.ndarray:
        k1, k2, d0, rb = x
        veh = VehicleParams(m=base.m, Iz=base.Iz, a=base.a, b=base.b, k1=-k1, k2=-k2, i=base.i)
        r, _ = run(veh, d0)
        return scipy.signal.sosfiltfilt(sos, r) + rb - r_meas

    x0 = np.array([70000.0, 90000.0, 0.0, 0.0])
    fit = scipy.optimize.least_squares(residual, x0, x_scale=[1e4, 1e4, 1e-3, 1e-3],
                                       bounds=([2e4, 2e4, -0.05, -0.05], [3e5, 3e5, 0.05, 0.05]))
    k1, k2, d0, rb = fit.x
    fitted = VehicleParams(m=base.m, Iz=base.Iz, a=base.a, b=base.b, k1=-k1, k2=-k2, i=base.i,
                           name="fitted")
    print(f"comma2k19 segment 40: {t[-1]:.0f} s, speed {u.min():.1f}-{u.max():.1f} m/s, "
          f"|steering| <= {np.degrees(np.abs(dsw).max()):.1f} deg")
    for name, veh, off, bias in (("default car (no fit)", VehicleParams(), 0.0, 0.0),
                                 ("RAV4-like, fitted", fitted, d0, rb)):
        r, ay = run(veh, off)
        r = scipy.signal.sosfiltfilt(sos, r) + bias
        ay = scipy.signal.sosfiltfilt(sos, ay)
        ay_off = float(np.mean(ay_meas - ay))
        print(f"  {name:<22} K = {veh.stability_factor:.2e} s^2/m^2, i = {veh.i:.1f}: "
              f"yaw-rate VAF {vaf(r_meas, r):5.1f} %, a_y VAF {vaf(ay_meas, ay + ay_off):5.1f} % "
              f"(a_y offset {ay_off:+.2f} m/s^2)")
    print(f"  fitted offsets: steering {math.degrees(d0):+.2f} deg, gyro {rb:+.4f} rad/s")


if __name__ == "__main__":
    main()
