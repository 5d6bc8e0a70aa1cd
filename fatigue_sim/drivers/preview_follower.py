"""The paper's neural preview-follower driver (Zhao 2015 eq. 3, 4; DESIGN.md §3.3).

Command at step k [rad, steering wheel]::

    T_q1 = max(T_h + t_d + T_1(u) − T_y1(u), 0.05)                      (eq. 4)
    T_q2 = T_h T_1 + t_d²/2 + (t_d − T_y1)(T_h + T_1 − T_y1) + T_2 − T_y2
    K0   = T_p³ / (6 T_q1)                                               (eq. 3)
    c    = (f_p − y − T_p ẏ + (K0 − T_p²/2) ÿ) / (K0 G_ay(u))
    δ_sw = e^{−t_d s} / (1 + T_h s) · c + n,   n ~ N(0, noise_std²) per sample

The neuron weights on (f_p, y, ẏ, ÿ) are (1, −1, −T_p, K0 − T_p²/2) and the output gain is
1/(K0 G_ay): the gain with zero steady-state error on a constant-radius curve in the small-angle
limit (derived; the paper does not print it). ``form="correction"`` gives eq. 2's classic
preview-follower c = (1 + T_c s) ÿ*/G_ay with ÿ* = 2(f_p − y − T_p ẏ)/T_p² and
T_c = t_d + T_h + T_1 − T_y1 − a T_p/3 (blend ``a``; the derivative by a backward difference).
The driver's vehicle coefficients come from its own vehicle model, evaluated at max(u, u_min).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .. import _kernels as K
from .. import linear
from .._validate import check_choice, check_scalar
from ..vehicle import VehicleParams
from ._pf_step import N_CACHE, N_TERMS, first_nonfinite_row, pf_act
from .protocol import BaseDriver

FORMS = ("neural", "correction")
DRIVER_MIN_SPEED = 8.0  # m/s: below it the driver's coefficients are clamped (DESIGN.md §3.1)


@dataclass(frozen=True)
class DriverParams:
    """Driver-model parameters.

    Parameters
    ----------
    Tp : float
        Preview time T_p [s], in (0, 10]; a simulation also needs it on its preview grid.
    Th : float
        Operating (lag) time constant T_h [s], in (0, 2].
    td : float
        Neural reaction delay t_d [s], in (0, 2]; a simulation needs t_d ≥ 2 dt.
    noise_std : float
        Standard deviation of the white steering-wheel disturbance per sample [rad], in [0, 0.5].
    """

    Tp: float
    Th: float
    td: float
    noise_std: float = 0.0

    def __post_init__(self) -> None:
        for name, hi in (("Tp", 10.0), ("Th", 2.0), ("td", 2.0)):
            object.__setattr__(self, name, check_scalar(
                f"DriverParams.{name}", getattr(self, name), 0.0, hi, lo_open=True, unit="s"))
        object.__setattr__(self, "noise_std", check_scalar(
            "DriverParams.noise_std", self.noise_std, 0.0, 0.5, unit="rad"))

    def to_dict(self) -> dict[str, float]:
        return {"Tp": self.Tp, "Th": self.Th, "td": self.td, "noise_std": self.noise_std}


class DriverCoefficients(NamedTuple):
    """Coefficients of the neural preview-follower at one speed (times in s)."""

    Tq1: float
    Tq2: float
    K0: float
    weights: np.ndarray  # on (f_p, y, ẏ, ÿ)
    gain: float  # 1 / (K0 G_ay) [rad per m]
    Tc: float  # eq. 2 correction time (for form="correction")


class PreviewFollowerDriver(BaseDriver):
    """The paper's preview-follower as a driver for :func:`fatigue_sim.simulate`.

    It also drives the lane-following environments from observations alone (the driver
    protocol of :mod:`fatigue_sim.drivers.protocol`: ``bind(env)``, ``reset(seed=None)``,
    ``act(obs)``, ``act_batch(obs)``): it interpolates the observed preview profile at its own
    T_p (Catmull-Rom, as ``simulate``), commands with its own vehicle model, delays and lags the
    command exactly (DESIGN.md §3.3) and adds the disturbance from
    ``numpy.random.default_rng(seed)``, one standard normal per step, so that in the env
    (action_repeat = 1, float64) it reproduces ``simulate(..., seed=seed)``. Without a vehicle
    model of its own it uses the true car passed to ``bind(env, vehicle=...)`` (as ``simulate``
    does; :func:`fatigue_sim.rollout` passes it), else the default car.

    Parameters
    ----------
    params : DriverParams
    vehicle : VehicleParams, optional
        The driver's internal vehicle model (default: the default car). For the linear car the
        true vehicle is the natural choice; a mismatch models a driver who misjudges the car.
    form : {"neural", "correction"}
        Eq. 3 neural form (default) or eq. 2 correction-link form.
    blend : float
        The "a" of eq. 2 (correction form only), in [0, 1].
    u_min : float
        Speed [m/s] below which the driver's coefficients are clamped.
    """

    def __init__(self, params: DriverParams, vehicle: VehicleParams | None = None, *,
                 form: str = "neural", blend: float = 1.0,
                 u_min: float = DRIVER_MIN_SPEED) -> None:
        if not isinstance(params, DriverParams):
            raise ValueError(f"params must be DriverParams, got {type(params).__name__}")
        if vehicle is not None and not isinstance(vehicle, VehicleParams):
            raise ValueError(f"vehicle must be VehicleParams, got {type(vehicle).__name__}")
        self.params = params
        self.vehicle = vehicle
        self.form = check_choice("form", form, FORMS)
        self.blend = check_scalar("blend", blend, 0.0, 1.0)
        self.u_min = check_scalar("u_min", u_min, 1.0, 40.0, unit="m/s")

    def __repr__(self) -> str:
        veh = self.vehicle.name if self.vehicle else "default"
        return f"PreviewFollowerDriver({self.params}, vehicle={veh!r}, form={self.form!r})"

    def to_dict(self) -> dict[str, Any]:
        """JSON form: the parameters, form, blend, u_min and the driver's own vehicle model."""
        return {**self.params.to_dict(), "form": self.form, "blend": self.blend,
                "u_min": self.u_min,
                "vehicle": None if self.vehicle is None else self.vehicle.to_dict()}

    def internal_vehicle(self, true_vehicle: VehicleParams | None = None) -> VehicleParams:
        """The vehicle model the driver uses (its own, else the true one, else the default).

        The true car must be a VehicleParams: for a complex car pass its equivalent 2-DOF car
        (:func:`fatigue_sim.equivalent.equivalent_2dof`, what ``simulate`` and ``rollout``
        give the driver).
        """
        if self.vehicle is None and true_vehicle is not None and not isinstance(
                true_vehicle, VehicleParams):
            raise ValueError(f"vehicle: the driver's internal model must be a VehicleParams (a "
                             f"linear 2-DOF car), got {type(true_vehicle).__name__}; for a "
                             f"ComplexVehicle bind the driver with its equivalent 2-DOF car, "
                             f"fatigue_sim.equivalent.equivalent_2dof(vehicle) (rollout does)")
        return self.vehicle or true_vehicle or VehicleParams()

    def packed(self) -> np.ndarray:
        """(Tp, Th, td, noise_std, form, blend, u_min) as the kernels take it."""
        p = self.params
        return np.array([p.Tp, p.Th, p.td, p.noise_std, FORMS.index(self.form), self.blend,
                         self.u_min])

    def coefficients(self, u: float, true_vehicle: VehicleParams | None = None
                     ) -> DriverCoefficients:
        """T_q1, T_q2 (eq. 4), K0 and the neuron weights (eq. 3), gain, T_c (eq. 2) at ``u``."""
        u = check_scalar("u", u, 1.0, None, unit="m/s")
        veh = self.internal_vehicle(true_vehicle)
        G, T1, T2, Ty1, Ty2 = veh.tf(max(u, self.u_min))
        p = self.params
        K0, w4, gain = K.driver_gains(p.Tp, p.Th, p.td, G, T1, Ty1)
        Tq1 = linear.tq1(p.Th, p.td, T1, Ty1)
        Tq2 = p.Th * T1 + p.td**2 / 2 + (p.td - Ty1) * (p.Th + T1 - Ty1) + T2 - Ty2
        Tc = linear.correction_time(p.Tp, p.Th, p.td, T1, Ty1, self.blend)
        return DriverCoefficients(Tq1=Tq1, Tq2=Tq2, K0=K0,
                                  weights=np.array([1.0, -1.0, -p.Tp, w4]), gain=gain, Tc=Tc)


    # ---- driver protocol (acting from observations) --------------------------------------------
    _NOISE_BLOCK = 256
    _HIST_START = 1024
    # HIST[b, k] (command history) and ZBUF[b, j] (drawn normals) are stored step-major,
    # (steps, rows) in memory, and used through their (rows, steps) views: one decision of all
    # rows reads and writes entries k-d-1..k of every row's history and entry ZPOS[b] of its
    # normals, which then lie in a few contiguous lines instead of one line and one 4-KiB page
    # per row (pf_act in a driven 1024-env loop: 52 -> 21 ns per row).

    def _on_bind(self) -> None:
        lay = self.layout
        lay.preview.check_tp(self.params.Tp, "DriverParams.Tp")
        T = lay.step_period
        if self.params.td < 2 * T - 1e-12:
            raise ValueError(f"DriverParams.td must be >= 2 x the decision period "
                             f"({2 * T:g} s) to act in this env (the delay is interpolated over "
                             f"4 past commands), got {self.params.td:g}")
        self._rt.n = 0

    def _row_params(self, idx: np.ndarray, seeds: list[Any] | None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Packed driver parameters and internal vehicle model for rows ``idx``."""
        dp = np.broadcast_to(self.packed(), (len(idx), K.N_DRV))
        pv = np.stack([self.internal_vehicle(self.vehicle_hint(int(i))).packed() for i in idx])
        return dp, pv

    def _init_rows(self, n: int, seeds: list[Any]) -> None:
        rows = self._rt.rows
        rows["DP"] = np.zeros((n, K.N_DRV))
        rows["PV"] = np.zeros((n, K.N_VEH))
        rows["HIST"] = np.zeros((self._HIST_START, n)).T  # step-major (see above)
        rows["K"] = np.zeros(n, dtype=np.int64)
        rows["DELTA"] = np.zeros(n)
        rows["YSTAR"] = np.full(n, np.nan)
        rows["ZBUF"] = np.zeros((self._NOISE_BLOCK, n)).T  # step-major as HIST
        rows["ZPOS"] = np.full(n, self._NOISE_BLOCK, dtype=np.int64)
        rows["RNG"] = [None] * n
        rows["OUT"] = np.zeros((3, n))
        rows["KEY"] = np.full((n, N_CACHE), np.nan)  # cached speed-dependent terms (pf_act)
        rows["TERMS"] = np.zeros((n, N_TERMS))
        self._reset_rows(np.arange(n), seeds)

    def _reset_rows(self, idx: np.ndarray, seeds: list[Any] | None) -> None:
        rows = self._rt.rows
        rows["HIST"][idx] = 0.0
        rows["K"][idx] = 0
        rows["DELTA"][idx] = 0.0
        rows["YSTAR"][idx] = np.nan
        rows["KEY"][idx] = np.nan  # a new internal model: recompute the terms
        dp, pv = self._row_params(idx, seeds)
        rows["DP"][idx] = dp
        rows["PV"][idx] = pv
        if seeds is not None:
            for i, s in zip(idx, seeds):
                rows["RNG"][i] = np.random.default_rng(s)
                rows["ZPOS"][i] = self._NOISE_BLOCK

    def _checked_obs(self, obs: np.ndarray) -> np.ndarray:
        """A float32 or float64 batch as it is (C-contiguous; other dtypes as float64), or
        ValueError if an entry is NaN or infinite: the kernel reads the entries it uses as
        float64, which gives the numbers of a float64 copy without making one, and the
        finiteness pass is compiled (before any row state changes)."""
        if obs.dtype != np.float32 and obs.dtype != np.float64:
            obs = obs.astype(np.float64)
        obs = np.ascontiguousarray(obs)
        if first_nonfinite_row(obs) >= 0:
            raise ValueError("obs must be finite")
        return obs

    def _refill_normals(self) -> None:
        """Refill the noise block of every row that has used its block up (each row's own
        generator, in step order); the kernel takes row b's normal at ZBUF[b, ZPOS[b]]."""
        rows = self._rt.rows
        pos = rows["ZPOS"]
        buf = rows["ZBUF"]
        for b in np.flatnonzero(pos >= self._NOISE_BLOCK):
            buf[b] = rows["RNG"][b].standard_normal(self._NOISE_BLOCK)
            pos[b] = 0

    def _steer(self, obs: np.ndarray) -> np.ndarray:
        rows = self._rt.rows
        n = obs.shape[0]
        hist = rows["HIST"]
        if int(rows["K"].max()) >= hist.shape[1]:
            grown = np.zeros((2 * hist.shape[1], n)).T
            grown[:, : hist.shape[1]] = hist
            rows["HIST"] = hist = grown
        draw = bool((rows["DP"][:, K.DRV_NOISE] > 0.0).any())
        if draw:
            self._refill_normals()
        out = rows["OUT"]
        lay = self.layout
        pf_act(obs, rows["DP"], rows["PV"], lay.preview.dtau, lay.step_period, hist, rows["K"],
               rows["DELTA"], rows["YSTAR"], rows["ZBUF"], rows["ZPOS"], draw, rows["KEY"],
               rows["TERMS"], out[0], out[1], out[2])
        self._rt.last_delta_cmd = out[1].copy()
        self._rt.last_noise = out[2].copy()
        return out[0].copy()


def as_driver(driver: Any) -> PreviewFollowerDriver:
    """Accept DriverParams or PreviewFollowerDriver."""
    if isinstance(driver, PreviewFollowerDriver):
        return driver
    if isinstance(driver, DriverParams):
        return PreviewFollowerDriver(driver)
    raise ValueError(f"driver must be DriverParams or PreviewFollowerDriver, "
                     f"got {type(driver).__name__}")
