"""Baseline identifiers: GA (pymoo), CMA-ES (pycma), DE and least squares (scipy), random search.

Each wraps a well-kept library; the evaluation counter of :mod:`.base` sees every call, including
the finite-difference Jacobians of least squares (evaluated as one vectorised batch). "Tight"
settings for precise work are the ``tight=True`` option of :class:`CMAES`, :class:`DE` and
:class:`LSQ`; the values are listed in each Options class.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize
from scipy.stats import qmc

from .._validate import check_choice, check_int, check_scalar
from .base import BudgetExhausted, Identifier, Problem, central_jacobian, register_identifier


@contextlib.contextmanager
def _global_numpy_seed(rng: np.random.Generator) -> Iterator[None]:
    """Seed numpy's legacy global state from ``rng`` for a library that uses it; restore after."""
    state = np.random.get_state()  # noqa: NPY002 (pycma may draw from it)
    np.random.seed(int(rng.integers(0, 2**32 - 1)))  # noqa: NPY002
    try:
        yield
    finally:
        np.random.set_state(state)  # noqa: NPY002


# --------------------------------------------------------------------------------------------
# random search
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RandomOptions:
    """Uniform random search: ``batch`` points per evaluation call (default 90)."""

    batch: int = 90

    def __post_init__(self) -> None:
        check_int("batch", self.batch, 1, 10_000_000)


@register_identifier
class RandomSearch(Identifier):
    """Uniform random sampling of the box until the budget is spent (a yardstick)."""

    name = "random"
    Options = RandomOptions

    def run(self, problem: Problem) -> None:
        while problem.remaining > 0:
            m = min(self.options.batch, problem.remaining)
            problem.evaluate(problem.from_unit(problem.rng.random((m, problem.dim))))
            problem.nit += 1
        problem.message = "budget spent"


# --------------------------------------------------------------------------------------------
# GA (pymoo)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GAOptions:
    """Real-coded GA (pymoo's ``GA``: tournament selection, SBX crossover, polynomial mutation).

    Parameters
    ----------
    pop_size : int
        Population (default 90, RCQGA's generation size at the paper's defaults).
    sbx_prob, sbx_eta : float
        SBX crossover probability and distribution index (pymoo defaults 0.9 and 15).
    pm_eta : float
        Polynomial-mutation distribution index (pymoo default 20; probability 1/D).
    eliminate_duplicates : bool
        pymoo's duplicate elimination (default True).
    """

    pop_size: int = 90
    sbx_prob: float = 0.9
    sbx_eta: float = 15.0
    pm_eta: float = 20.0
    eliminate_duplicates: bool = True

    def __post_init__(self) -> None:
        check_int("pop_size", self.pop_size, 2, 1_000_000)
        check_scalar("sbx_prob", self.sbx_prob, 0.0, 1.0)
        check_scalar("sbx_eta", self.sbx_eta, 0.0, 1000.0, lo_open=True)
        check_scalar("pm_eta", self.pm_eta, 0.0, 1000.0, lo_open=True)


@register_identifier
class GA(Identifier):
    """Real-coded genetic algorithm through pymoo's ask/tell interface."""

    name = "ga"
    Options = GAOptions

    def run(self, problem: Problem) -> None:
        from pymoo.algorithms.soo.nonconvex.ga import GA as PymooGA
        from pymoo.core.evaluator import Evaluator
        from pymoo.core.problem import Problem as PymooProblem
        from pymoo.operators.crossover.sbx import SBX
        from pymoo.operators.mutation.pm import PM
        from pymoo.problems.static import StaticProblem

        o = self.options
        pp = PymooProblem(n_var=problem.dim, n_obj=1, xl=problem.lower, xu=problem.upper)
        alg = PymooGA(pop_size=o.pop_size, crossover=SBX(prob=o.sbx_prob, eta=o.sbx_eta),
                      mutation=PM(eta=o.pm_eta), eliminate_duplicates=o.eliminate_duplicates)
        alg.setup(pp, termination=("n_eval", problem.remaining), seed=problem.seed_int(),
                  verbose=False)
        while alg.has_next():
            pop = alg.ask()
            X = pop.get("X")
            if len(X) > problem.remaining:
                problem.message = "budget: generation not started"
                return
            F = problem.evaluate(X)
            Evaluator().eval(StaticProblem(pp, F=F[:, None]), pop)
            alg.tell(infills=pop)
            problem.nit += 1
        problem.message = "pymoo termination"


# --------------------------------------------------------------------------------------------
# CMA-ES (pycma)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CMAESOptions:
    """CMA-ES (pycma) on the box scaled to [0, 1]^D, with IPOP restarts.

    Parameters
    ----------
    sigma0 : float
        Initial step in the unit box (default 0.25).
    popsize : int or None
        λ (default pycma's 4 + 3 ln D).
    restarts : int
        IPOP restarts with a doubled population after a run stops (default 2).
    tolx, tolfun : float
        pycma stopping tolerances (defaults 1e-9 in the unit box and 1e-14).
    tight : bool
        Precise-work preset: tolx = 1e-13, tolfun = 0, tolfunhist = 0, tolstagnation off
        (runs until the step is below 1e-13 of the box, or the budget).
    """

    sigma0: float = 0.25
    popsize: int | None = None
    restarts: int = 2
    tolx: float = 1e-9
    tolfun: float = 1e-14
    tight: bool = False

    def __post_init__(self) -> None:
        check_scalar("sigma0", self.sigma0, 0.0, 1.0, lo_open=True)
        if self.popsize is not None:
            check_int("popsize", self.popsize, 2, 1_000_000)
        check_int("restarts", self.restarts, 0, 1000)
        check_scalar("tolx", self.tolx, 0.0, 1.0)
        check_scalar("tolfun", self.tolfun, 0.0, 1.0)


class _LeanBoxRepair:
    """pycma's ``BoundTransform.repair`` of one solution, on Python floats: the same numbers.

    pycma maps every sampled solution into the box with
    ``BoxConstraintsLinQuadTransformation.__call__``: five masked numpy updates (periodic shift,
    two reflections, the two quadratic margins) on a D-vector, ~25 µs of numpy dispatch per
    solution for D = 3 — a tenth of a CMA-ES run on the ML objective. This applies the same
    IEEE operations in the same order per coordinate (elementwise float64 arithmetic is the
    same whether numpy or Python performs it; ``**2`` is a square, the periodic shift's floor
    division is numpy's own), so it returns the same bits. Like pycma it returns ``x`` itself
    when no coordinate needed a change and a new array otherwise. Anything but a float64
    vector of the transformation's length goes to pycma's own method, and
    :func:`_lean_repair` installs it only after it reproduced pycma on points in every
    branch (so another pycma version with another transformation keeps its own).
    """

    def __init__(self, handler: Any, dim: int) -> None:
        tf = handler.bounds_tf
        if len(tf._lb) != dim:  # what pycma's first call of the transformation does
            tf.initialize(dim)
        self._orig = handler.repair
        self._n = len(tf._lb)
        self._coef = [(float(lb), float(ub), float(al), float(au)) for lb, ub, al, au in
                      zip(tf._lb, tf._ub, tf._al, tf._au)]

    def __call__(self, x: Any, copy_if_changed: bool = True) -> Any:
        if (type(x) is not np.ndarray or x.dtype != np.float64 or x.ndim != 1
                or x.shape[0] != self._n or not copy_if_changed):
            return self._orig(x, copy_if_changed)
        vals = x.tolist()
        changed = False
        for i, (lb, ub, al, au) in enumerate(self._coef):
            y = vals[i]
            w = (ub - lb) / 2.0
            if y < lb - 2 * al - w or y > ub + 2 * au + w:
                r = 2 * (ub - lb + al + au)
                s = lb - 2 * al - w
                y = y - r * float(np.floor_divide(y - s, r))
                changed = True
            if y > ub + au:
                y = y - 2 * (y - ub - au)
                changed = True
            if y < lb - al:
                y = y + 2 * (lb - al - y)
                changed = True
            if y < lb + al:
                t = y - (lb - al)
                y = lb + t * t / 4 / al
                changed = True
            if y > ub - au:
                t = y - (ub + au)
                y = ub - t * t / 4 / au
                changed = True
            vals[i] = y
        return np.array(vals) if changed else x


def _lean_repair(es: Any) -> None:
    """Give the pycma instance ``es`` the lean repair of :class:`_LeanBoxRepair` if its
    boundary handler is pycma's linear-quadratic box transformation and the lean version
    reproduces it bit for bit on points in every branch; otherwise leave it unchanged."""
    from cma.boundary_handler import BoundTransform
    from cma.transformations import BoxConstraintsLinQuadTransformation

    bh = es.boundary_handler
    if type(bh) is not BoundTransform or \
            type(bh.bounds_tf) is not BoxConstraintsLinQuadTransformation:
        return
    lean = _LeanBoxRepair(bh, int(es.N_pheno))
    n = lean._n
    lo, hi = (np.array([c[j] for c in lean._coef]) for j in (0, 1))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return  # probed on the box's scale below: finite boxes only (CMAES: the unit box)
    key = (n, tuple(lean._coef))
    if key in _REPAIR_VERIFIED:  # probed before in this process (each restart is a new es)
        if _REPAIR_VERIFIED[key]:
            bh.repair = lean
        return
    _REPAIR_VERIFIED[key] = False
    probe = np.array([-7.3, -1.2, -0.6, -0.31, -0.1, -0.05, -0.02, 0.0, 0.01, 0.05, 0.3, 0.5,
                      0.94, 0.97, 1.0, 1.03, 1.08, 1.2, 1.6, 2.4, 9.1, 1e-17, 1 - 1e-16])
    for k in range(probe.size):
        x = lo + np.resize(np.roll(probe, k), n) * (hi - lo)  # in units of the box
        a = np.asarray(bh.repair(x.copy()))
        b = lean(x.copy())
        if a.tobytes() != b.tobytes():
            return
    _REPAIR_VERIFIED[key] = True
    bh.repair = lean


_REPAIR_VERIFIED: dict[tuple[int, tuple[tuple[float, float, float, float], ...]], bool] = {}
"""The probe's verdict per (dimension, bounds and margins) of :func:`_lean_repair`."""


@register_identifier
class CMAES(Identifier):
    """CMA-ES through pycma's ask/tell; every draw from the problem's rng."""

    name = "cmaes"
    Options = CMAESOptions

    def run(self, problem: Problem) -> None:
        import cma

        o = self.options
        D = problem.dim
        rng = problem.rng
        lam = o.popsize or int(4 + math.floor(3 * math.log(D)))
        x0u = None if problem.x0 is None else problem.to_unit(problem.x0)
        stops = []
        with _global_numpy_seed(rng):
            for run in range(o.restarts + 1):
                start = x0u if (run == 0 and x0u is not None) else rng.random(D)
                opts = {"bounds": [0.0, 1.0], "popsize": lam, "verbose": -9,
                        "randn": lambda *s: rng.standard_normal(s), "seed": np.nan,
                        "maxfevals": problem.remaining, "tolx": o.tolx, "tolfun": o.tolfun,
                        # pycma's default reads options from ./cma_signals.in in every
                        # stop() (a stat per iteration; a stray file would change the run);
                        # "" switches that off (None would make pycma evaluate its default
                        # again in every stop(), with a warning)
                        "signals_filename": ""}
                if o.tight:
                    opts.update({"tolx": 1e-13, "tolfun": 0.0, "tolfunhist": 0.0,
                                 "tolstagnation": 10**9, "tolflatfitness": 10**9})
                es = cma.CMAEvolutionStrategy(np.clip(start, 0.0, 1.0), o.sigma0, opts)
                _lean_repair(es)  # the same numbers, less numpy dispatch
                while not es.stop():
                    Z = es.ask()
                    if len(Z) > problem.remaining:
                        problem.message = "budget"
                        return
                    f = problem.evaluate(problem.from_unit(np.asarray(Z)))
                    es.tell(Z, f.tolist())
                    problem.nit += 1
                stops.append(dict(es.stop()))
                if problem.remaining < 2 * lam:
                    break
                lam *= 2
        problem.extra["cma_stops"] = stops
        problem.message = f"{len(stops)} run(s), last stop {stops[-1] if stops else {}}"


# --------------------------------------------------------------------------------------------
# differential evolution (scipy)
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DEOptions:
    """scipy.optimize.differential_evolution, vectorised, deferred updating.

    Parameters
    ----------
    strategy : str
        scipy's strategy (default "best1bin").
    popsize : int
        Population multiplier: popsize · D members (default 15).
    mutation, recombination : float or tuple
        scipy defaults (0.5, 1) with dithering, and 0.7.
    tol, atol : float
        scipy's convergence tolerances (defaults 0.01, 0).
    init : str
        scipy's initialisation (default "latinhypercube").
    tight : bool
        Precise-work preset: tol = 0, atol = 1e-15 (runs to the budget unless the population's
        costs agree to 1e-15).
    """

    strategy: str = "best1bin"
    popsize: int = 15
    mutation: float | tuple[float, float] = (0.5, 1.0)
    recombination: float = 0.7
    tol: float = 0.01
    atol: float = 0.0
    init: str = "latinhypercube"
    tight: bool = False

    def __post_init__(self) -> None:
        check_int("popsize", self.popsize, 1, 100_000)
        check_scalar("recombination", self.recombination, 0.0, 1.0)
        check_scalar("tol", self.tol, 0.0, 1e6)
        check_scalar("atol", self.atol, 0.0, 1e6)
        check_choice("init", self.init, ("latinhypercube", "sobol", "halton", "random"))


@register_identifier
class DE(Identifier):
    """Differential evolution (scipy), the whole population per call."""

    name = "de"
    Options = DEOptions

    def run(self, problem: Problem) -> None:
        o = self.options
        S = o.popsize * problem.dim
        maxiter = max(0, problem.remaining // S - 1)
        if maxiter == 0 and problem.remaining < S:
            problem.message = f"budget {problem.remaining} below one population ({S})"
            raise BudgetExhausted(problem.message)
        tol, atol = (0.0, 1e-15) if o.tight else (o.tol, o.atol)
        res = scipy.optimize.differential_evolution(
            lambda x: problem.evaluate(np.asarray(x).T), problem.bounds, strategy=o.strategy,
            maxiter=maxiter, popsize=o.popsize, tol=tol, atol=atol, mutation=o.mutation,
            recombination=o.recombination, rng=problem.rng, polish=False, init=o.init,
            updating="deferred", vectorized=True, x0=problem.x0)
        problem.nit = int(res.nit)
        problem.message = str(res.message)


# --------------------------------------------------------------------------------------------
# least squares (scipy), multistart
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LSQOptions:
    """scipy.optimize.least_squares (trust-region reflective, bounded) from several starts.

    Parameters
    ----------
    n_starts : int
        Starts from a scrambled Sobol' sequence over the box (default 8; ``x0``, when given, is
        the first).
    ftol, xtol, gtol : float
        scipy's tolerances (defaults 1e-10).
    diff_step : float
        Central-difference step relative to the box width (default 1e-6), used when the problem
        has no exact Jacobian; the 2·D perturbed points are evaluated in one vectorised call
        (counted: 2·D evaluations per Jacobian). With exact Gauss–Newton terms (the replay
        objective's forward mode) a residual and its Jacobian count 1 + D evaluations.
    max_nfev_per_start : int or None
        Cap on scipy's function evaluations of one start (default: the remaining budget).
    tight : bool
        Precise-work preset: ftol = xtol = gtol = 1e-15.
    """

    n_starts: int = 8
    ftol: float = 1e-10
    xtol: float = 1e-10
    gtol: float = 1e-10
    diff_step: float = 1e-6
    max_nfev_per_start: int | None = None
    tight: bool = False

    def __post_init__(self) -> None:
        check_int("n_starts", self.n_starts, 1, 100_000)
        for name in ("ftol", "xtol", "gtol"):
            check_scalar(name, getattr(self, name), 1e-16, 1.0)
        check_scalar("diff_step", self.diff_step, 1e-12, 0.1)
        if self.max_nfev_per_start is not None:
            check_int("max_nfev_per_start", self.max_nfev_per_start, 1, 10**9)


def compressed_terms(f: float, g: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A residual vector r̃ (D + 1,) and Jacobian J̃ (D + 1, D) with the Gauss–Newton terms given.

    J̃ᵀJ̃ = A, J̃ᵀr̃ = g and ‖r̃‖² = f (= ‖r‖²): the thin-QR compression of a least-squares
    problem with many residuals, built from the normal equations (A = VΛVᵀ, J̃ = Λ^½Vᵀ,
    r̃ = (Λ^−½Vᵀg, √(f − ‖Λ^−½Vᵀg‖²))). The trust-region subproblem ‖J̃p + r̃‖² = ‖Jp + r‖² is the
    same for every step p, so a trust-region method takes the same steps as on (r, J).
    """
    lam, V = np.linalg.eigh(0.5 * (A + A.T))
    tiny = max(float(lam[-1]), 0.0) * 1e-15
    rt = np.zeros(g.size + 1)
    Jt = np.zeros((g.size + 1, g.size))
    if lam[0] > tiny:  # every eigenvalue (ascending) kept: the masks below select nothing
        s = np.sqrt(lam)
        Jt[:-1] = s[:, None] * V.T
        y = (V.T @ g) / s
        rt[:-1] = y
        rt[-1] = math.sqrt(max(f - float(y @ y), 0.0))
        return rt, Jt
    pos = lam > tiny
    s = np.sqrt(np.where(pos, lam, 0.0))
    Jt[:-1] = s[:, None] * V.T
    y = np.where(pos, (V.T @ g) / np.where(pos, s, 1.0), 0.0)
    rt[:-1] = y
    rt[-1] = math.sqrt(max(f - float(y @ y), 0.0))
    return rt, Jt


def gauss_newton_least_squares(terms: Callable[[np.ndarray], tuple[float, np.ndarray,
                                                                     np.ndarray]],
                               x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, *, ftol: float,
                               xtol: float, gtol: float, max_nfev: int | None = None
                               ) -> scipy.optimize.OptimizeResult:
    """scipy's bounded trust-region least squares (``trf``) on exact Gauss–Newton terms.

    ``terms(x) -> (f, g, A)``: f = ‖r‖², g = Jᵀr, A = JᵀJ of the residual vector r(x) with its
    exact Jacobian. scipy sees the compressed problem of :func:`compressed_terms` (D + 1
    residuals instead of thousands): the same cost, gradient, Gauss–Newton matrix and hence the
    same iteration, at a fraction of scipy's per-iteration cost. One ``terms`` call per trial
    point (the Jacobian of an accepted point is the one computed with its residual).
    """
    last: dict[str, Any] = {}

    def at(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = x.tobytes()
        if last.get("key") != key:
            f, g, A = terms(x)
            last["key"] = key
            last["val"] = compressed_terms(float(f), np.asarray(g), np.asarray(A))
        return last["val"]

    x0 = np.clip(np.asarray(x0, dtype=float), lo, hi)
    x0 = np.clip(x0, lo + 1e-10 * (hi - lo), hi - 1e-10 * (hi - lo))
    if _TRF is None:  # another scipy: its public entry point
        return scipy.optimize.least_squares(lambda x: at(x)[0], x0, jac=lambda x, *_: at(x)[1],
                                            bounds=(lo, hi), method="trf", x_scale=hi - lo,
                                            ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_nfev)
    return _trf_direct(at, x0, lo, hi, ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_nfev)


def _scipy_trf() -> tuple[Any, ...] | None:
    """scipy's trust-region reflective solver and the helpers ``least_squares`` prepares its
    arguments with, if their signatures are scipy 1.17's, which :func:`_trf_direct` was
    written against (a test checks its steps against ``least_squares``); else None (then
    ``least_squares`` itself is called)."""
    try:
        import importlib
        import inspect

        ls = importlib.import_module("scipy.optimize._lsq.least_squares")
        trf = importlib.import_module("scipy.optimize._lsq.trf").trf
        common = importlib.import_module("scipy.optimize._lsq.common")
        expected = ["fun", "jac", "x0", "f0", "J0", "lb", "ub", "ftol", "xtol", "gtol",
                    "max_nfev", "x_scale", "loss_function", "tr_solver", "tr_options",
                    "verbose", "callback"]
        if list(inspect.signature(trf).parameters) != expected:
            return None
        if list(inspect.signature(ls.check_x_scale).parameters) != ["x_scale", "x0", "method"]:
            return None
        return (trf, ls.prepare_bounds, ls.check_x_scale, ls.check_tolerance,
                common.in_bounds, common.make_strictly_feasible, ls.TERMINATION_MESSAGES)
    except (ImportError, AttributeError, TypeError, ValueError):
        return None


_TRF = _scipy_trf()


def _trf_direct(at: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], x0: np.ndarray,
                lo: np.ndarray, hi: np.ndarray, *, ftol: float, xtol: float, gtol: float,
                max_nfev: int | None) -> scipy.optimize.OptimizeResult:
    """``scipy.optimize.least_squares(fun, x0, jac, bounds=(lo, hi), method="trf",
    x_scale=hi - lo, ...)`` for a dense Jacobian and the linear loss, without its wrappers.

    The same argument preparation, in the same order (``prepare_bounds``, ``check_x_scale``,
    ``check_tolerance``, ``make_strictly_feasible``), then scipy's own ``trf`` on the plain
    functions. ``least_squares`` would hand ``trf`` a ``VectorFunction`` that caches the last
    point's values and copies arrays on every call (~20 % of a small problem's iteration);
    ``at`` caches the last point itself, so ``trf`` sees the same values at the same points
    and takes the same steps (tested against ``least_squares``: same x, cost, nfev, njev,
    status).
    """
    trf, prepare_bounds, check_x_scale, check_tolerance, in_bounds, feasible, messages = _TRF
    x0 = np.atleast_1d(x0).astype(float)
    lb, ub = prepare_bounds((lo, hi), x0.shape[0])
    if not in_bounds(x0, lb, ub):
        raise ValueError("Initial guess is outside of provided bounds")
    x_scale = check_x_scale(hi - lo, x0, "trf")
    ftol, xtol, gtol = check_tolerance(ftol, xtol, gtol, "trf")
    x0 = feasible(x0, lb, ub)

    def fun(x: np.ndarray) -> np.ndarray:
        return np.atleast_1d(at(x)[0]).copy()

    def jac(x: np.ndarray) -> np.ndarray:
        return np.atleast_2d(at(x)[1]).copy()

    f0 = fun(x0)
    J0 = jac(x0)
    if not np.all(np.isfinite(f0)):
        raise ValueError("Residuals are not finite in the initial point.")
    result = trf(fun, jac, x0, f0, J0, lb, ub, ftol, xtol, gtol, max_nfev, x_scale, None,
                 "exact", {}, 0, callback=None)
    result.message = messages[result.status]
    result.success = result.status > 0
    return result




def least_squares_from(problem: Problem, x0: np.ndarray, *, ftol: float, xtol: float,
                       gtol: float, diff_step: float, max_nfev: int | None = None
                       ) -> scipy.optimize.OptimizeResult:
    """One bounded least-squares run from x0 on the problem's counted residuals.

    With exact Gauss–Newton terms (``problem.has_gauss_newton``) scipy works on the compressed
    problem (:func:`gauss_newton_least_squares`); otherwise on the residual vectors with a
    central-difference Jacobian.
    """
    lo, hi = problem.lower, problem.upper
    if problem.has_gauss_newton:
        def terms(x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
            f, g, A = problem.gauss_newton(x[None, :])
            return float(f[0]), g[0], A[0]

        return gauss_newton_least_squares(terms, x0, lo, hi, ftol=ftol, xtol=xtol, gtol=gtol,
                                          max_nfev=max_nfev)
    h = diff_step * (hi - lo)

    def fun(x: np.ndarray) -> np.ndarray:
        return problem.residuals(x[None, :])[0]

    def jac(x: np.ndarray, *_: object) -> np.ndarray:
        return central_jacobian(problem.residuals, x, lo, hi, h)

    x0 = np.clip(np.asarray(x0, dtype=float), lo, hi)
    # least_squares needs a strictly feasible start
    x0 = np.clip(x0, lo + 1e-10 * (hi - lo), hi - 1e-10 * (hi - lo))
    return scipy.optimize.least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf",
                                        x_scale=hi - lo, ftol=ftol, xtol=xtol, gtol=gtol,
                                        max_nfev=max_nfev)


@register_identifier
class LSQ(Identifier):
    """Multistart bounded least squares on the residual vector (needs ``residuals`` or exact
    ``gauss_newton`` terms)."""

    name = "lsq"
    Options = LSQOptions

    def default_budget(self) -> int:
        return 4000

    def run(self, problem: Problem) -> None:
        if not (problem.has_residuals or problem.has_gauss_newton):
            raise ValueError("method 'lsq' needs a residual function (minimize(residuals=...))")
        o = self.options
        tol = (1e-15, 1e-15, 1e-15) if o.tight else (o.ftol, o.xtol, o.gtol)
        sob = qmc.Sobol(problem.dim, scramble=True, rng=problem.rng)
        m = max(0, math.ceil(math.log2(o.n_starts)))
        starts = problem.from_unit(sob.random_base2(m)[: o.n_starts])
        if problem.x0 is not None:
            starts = np.vstack([problem.x0[None, :], starts[:-1]])
        runs = []
        for x0 in starts:
            if problem.remaining < 2 * problem.dim + 1:  # one iteration of either Jacobian
                break
            try:
                res = least_squares_from(problem, x0, ftol=tol[0], xtol=tol[1], gtol=tol[2],
                                         diff_step=o.diff_step,
                                         max_nfev=o.max_nfev_per_start)
            except BudgetExhausted:
                problem.message = f"budget exhausted in start {len(runs) + 1}"
                break
            runs.append({"x": res.x.tolist(), "cost": float(2 * res.cost),
                         "status": int(res.status), "nfev": int(res.nfev)})
            problem.nit += 1
        problem.extra["starts"] = runs
        if not problem.message:
            problem.message = f"{len(runs)} start(s) converged"


__all__ = ["CMAES", "DE", "GA", "LSQ", "RandomSearch", "least_squares_from"]
