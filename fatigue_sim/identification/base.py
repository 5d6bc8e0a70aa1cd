"""The identifier protocol, the one evaluation counter, the registry and :func:`minimize`.

Modelled on :func:`scipy.optimize.differential_evolution`: a plain function over solver classes,
results as :class:`scipy.optimize.OptimizeResult`, ``callback(intermediate_result)``, ``rng`` and a
map-like ``workers``. An identifier is a class with a ``name``, an ``Options`` frozen dataclass
(every setting with a documented default; unknown keywords are rejected) and a method::

    def run(self, problem: Problem) -> None

that asks ``problem.evaluate(X)`` (a population (P, D) → costs (P,)) and, if it wants them,
``problem.residuals(X)`` (→ (P, m) residual vectors whose sum of squares is the cost). Both go
through one :class:`EvaluationCounter`, which counts *every* evaluation (a library's own counter
misses finite-difference calls), refuses a batch that would exceed the budget (raising
:class:`BudgetExhausted`, so ``n_evals ≤ budget`` always), keeps the best point and the history,
and calls the callback. Population identifiers (:class:`PopulationIdentifier`) are written as an
ask/tell state (like pycma's ``CMAEvolutionStrategy``): they implement ``start(bounds, rng)`` and
the one generation loop over ``ask()``/``tell()`` is the base class's.

Register your own with :func:`register_identifier`; :func:`minimize` runs any registered one.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable
from typing import Any, ClassVar, Protocol

import numba
import numpy as np
from scipy.optimize import OptimizeResult

from .._validate import check_int
from .option_types import check_options


def central_jacobian(residuals: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                     lo: np.ndarray, hi: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Jacobian of a batched residual function by central differences kept inside [lo, hi].

    ``residuals(X)`` maps (P, D) points to (P, n) residuals; the 2D points go in one batch.
    Steps are ``h``, shortened at the box so that no point leaves it.
    """
    D = x.size
    hp = np.minimum(h, hi - x)
    hm = np.minimum(h, x - lo)
    pts = np.repeat(x[None, :], 2 * D, axis=0)
    for j in range(D):
        pts[2 * j, j] += hp[j]
        pts[2 * j + 1, j] -= hm[j]
    R = residuals(pts)
    return np.stack([(R[2 * j] - R[2 * j + 1]) / (hp[j] + hm[j]) for j in range(D)], axis=1)


class BudgetExhausted(Exception):
    """Raised by the counter when a batch would exceed the evaluation budget."""


class StopIdentification(Exception):
    """Raised by the counter when the callback asks to stop."""


class EvaluationCounter:
    """Counts every objective evaluation, enforces the budget and records the history.

    Parameters
    ----------
    fun : callable
        ``fun(X) -> costs`` for X of shape (P, D) (``vectorized=True``), else ``fun(x) -> float``.
    budget : int
        Maximum number of evaluations (each row of X, each residual vector counts one).
    residuals : callable, optional
        ``residuals(X) -> (P, m)`` with ``sum(res**2, axis=1) == fun(X)``.
    vectorized : bool
        Whether ``fun`` takes a whole population.
    workers : map-like, optional
        ``workers(f, iterable)`` used to evaluate a non-vectorised ``fun`` row by row (e.g.
        ``multiprocessing.Pool().map``); default the builtin ``map``.
    callback : callable, optional
        ``callback(intermediate_result)`` after each batch (generation), with an OptimizeResult
        holding ``x, fun, nfev, nit``; returning True stops the identifier.
    gauss_newton : callable, optional
        ``gauss_newton(X) -> (f (P,), g (P, D), A (P, D, D))``: the cost f = Σ res², g = Jᵀres
        and A = JᵀJ with the exact Jacobian J of ``residuals`` (e.g. forward mode); a call
        counts 1 + D evaluations per point (the residual and D tangent directions).
    keep_history : bool
        Record the best cost after every evaluation (default True); False keeps only the count
        and the best point (for the many small batches of the interval computations).
    """

    def __init__(self, fun: Callable[..., Any], budget: int, *,
                 residuals: Callable[[np.ndarray], np.ndarray] | None = None,
                 vectorized: bool = True, workers: Callable[..., Iterable[Any]] | None = None,
                 callback: Callable[[OptimizeResult], Any] | None = None,
                 gauss_newton: Callable[[np.ndarray], tuple[np.ndarray, ...]] | None = None,
                 keep_history: bool = True) -> None:
        self.fun = fun
        self._gauss_newton = gauss_newton
        self._keep_history = keep_history
        self.budget = check_int("budget", budget, 1)
        self._residuals = residuals
        self.vectorized = vectorized
        self.workers = workers or map
        self.callback = callback
        self.n_evals = 0
        self.n_batches = 0
        self.best_x: np.ndarray | None = None
        self.best_f = np.inf
        self.first_batch_best = np.inf
        self._trace: list[np.ndarray] = []
        self.gen_nfev: list[int] = []
        self.gen_best: list[float] = []
        self.stopped_by_callback = False

    @property
    def remaining(self) -> int:
        return self.budget - self.n_evals

    def _reserve(self, n: int) -> None:
        if self.stopped_by_callback:
            raise StopIdentification
        if n > self.remaining:
            raise BudgetExhausted(f"{n} evaluations requested, {self.remaining} left")

    def _record(self, X: np.ndarray, f: np.ndarray) -> None:
        lean = not self._keep_history and self.callback is None  # perf-ident: the lean path
        k, fk, run = _scan(f, self.best_f, not lean)
        self.n_evals += len(f)
        if not lean:
            self._trace.append(run)
        if fk < self.best_f:
            self.best_f = fk
            self.best_x = np.array(X[k], dtype=float)
        if lean:
            self.n_batches += 1
            return
        if self.n_batches == 0:
            self.first_batch_best = fk
        self.n_batches += 1
        self.gen_nfev.append(self.n_evals)
        self.gen_best.append(self.best_f)
        if self.callback is not None:
            res = OptimizeResult(x=None if self.best_x is None else self.best_x.copy(),
                                 fun=self.best_f, nfev=self.n_evals, nit=self.n_batches)
            try:
                stop = self.callback(res)
            except StopIteration:
                stop = True
            if stop:
                self.stopped_by_callback = True

    def evaluate(self, X: Any) -> np.ndarray:
        """Costs of a population X (P, D); counts P evaluations."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        self._reserve(X.shape[0])
        if self.vectorized:
            f = np.asarray(self.fun(X), dtype=float).reshape(-1)
        else:
            f = np.array(list(self.workers(self.fun, list(X))), dtype=float).reshape(-1)
        if f.shape[0] != X.shape[0]:
            raise ValueError(f"the objective returned {f.shape[0]} values for {X.shape[0]} "
                             f"points")
        self._record(X, f)
        return f

    __call__ = evaluate

    @property
    def has_residuals(self) -> bool:
        return self._residuals is not None

    def residuals(self, X: Any) -> np.ndarray:
        """Residual vectors (P, m) of a population; counts P evaluations."""
        if self._residuals is None:
            raise ValueError("this problem has no residual function")
        X = np.atleast_2d(np.asarray(X, dtype=float))
        self._reserve(X.shape[0])
        R = np.atleast_2d(np.asarray(self._residuals(X), dtype=float))
        self._record(X, np.einsum("ij,ij->i", R, R))
        return R

    # ---- perf-ident (issue 13): exact Gauss-Newton terms for least squares --------------------
    @property
    def has_gauss_newton(self) -> bool:
        return self._gauss_newton is not None

    def gauss_newton(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(f, g, A) of a population (see the class docstring); counts P·(1 + D) evaluations."""
        if self._gauss_newton is None:
            raise ValueError("this problem has no Gauss-Newton function")
        X = np.atleast_2d(np.asarray(X, dtype=float))
        P, D = X.shape
        self._reserve(P * (1 + D))
        f, g, A = self._gauss_newton(X)
        f = np.asarray(f, dtype=float).reshape(-1)
        self._record(X, f)
        self.n_evals += P * D  # _record counted the P residual evaluations
        return f, np.asarray(g, dtype=float), np.asarray(A, dtype=float)
    # ---- end perf-ident ----------------------------------------------------------------------

    def history(self) -> dict[str, np.ndarray]:
        """Best cost so far after each evaluation and after each batch (generation)."""
        per_eval = np.concatenate(self._trace) if self._trace else np.empty(0)
        return {"best_per_eval": per_eval, "nfev_per_generation": np.array(self.gen_nfev),
                "best_per_generation": np.array(self.gen_best)}


class Problem:
    """What an identifier sees: bounds, dimension, the counted objective and its rng."""

    def __init__(self, counter: EvaluationCounter, bounds: np.ndarray, rng: np.random.Generator,
                 x0: np.ndarray | None = None) -> None:
        self.counter = counter
        self.bounds = bounds
        self.lower = bounds[:, 0].copy()
        self.upper = bounds[:, 1].copy()
        self.dim = bounds.shape[0]
        self.rng = rng
        self.x0 = x0
        self.message = ""
        self.nit = 0
        self.extra: dict[str, Any] = {}

    def evaluate(self, X: Any) -> np.ndarray:
        return self.counter.evaluate(X)

    def residuals(self, X: Any) -> np.ndarray:
        return self.counter.residuals(X)

    @property
    def has_residuals(self) -> bool:
        return self.counter.has_residuals

    def gauss_newton(self, X: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.counter.gauss_newton(X)

    @property
    def has_gauss_newton(self) -> bool:
        return self.counter.has_gauss_newton

    @property
    def remaining(self) -> int:
        return self.counter.remaining

    def to_unit(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X) - self.lower) / (self.upper - self.lower)

    def from_unit(self, Z: np.ndarray) -> np.ndarray:
        return self.lower + np.asarray(Z) * (self.upper - self.lower)

    def seed_int(self) -> int:
        """A 31-bit integer seed drawn from the rng, for libraries that want one."""
        return int(self.rng.integers(1, 2**31 - 1))


@dataclasses.dataclass(frozen=True)
class NoOptions:
    """An identifier without options."""


class Identifier:
    """Base class of identifiers: subclasses set ``name``, ``Options`` and implement ``run``.

    ``default_budget(options)`` gives the budget used when none is given.
    """

    name: ClassVar[str] = ""
    Options: ClassVar[type] = NoOptions

    def __init__(self, **options: Any) -> None:
        valid = {f.name for f in dataclasses.fields(self.Options)}
        unknown = set(options) - valid
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)} for method {self.name!r}; "
                             f"valid: {sorted(valid)}")
        check_options(self.Options, options, self.name)  # "False" is not a bool (issue 9)
        self.options = self.Options(**options)

    def default_budget(self) -> int:
        return 45_090

    def run(self, problem: Problem) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class AskTellState(Protocol):
    """One run of a population identifier, driven from outside (pycma's ask/tell interface).

    ``ask()`` returns the next population (P, D) to evaluate and ``tell(costs)`` takes its costs
    (P,) and breeds the next one; ``done`` is True after the last ``tell``. ``generation`` is the
    index of the generation the next ``ask`` returns (the initial one is 0),
    ``population_size`` its size P (known before ``ask``, which may draw random numbers), and
    ``generations_completed`` the generations after the initial one that were evaluated.
    """

    done: bool
    generation: int

    @property
    def population_size(self) -> int: ...

    @property
    def generations_completed(self) -> int: ...

    def ask(self) -> np.ndarray: ...

    def tell(self, costs: np.ndarray) -> None: ...


class PopulationIdentifier(Identifier):
    """An identifier written as an ask/tell state: subclasses implement :meth:`start`.

    :meth:`run` is the one generation loop: ask, evaluate through the counter, tell, until the
    state is done or the next generation would exceed the budget (then it is not started, so
    ``n_evals <= budget`` and every evaluated generation is complete).
    """

    def start(self, bounds: np.ndarray, rng: np.random.Generator) -> AskTellState:
        """A fresh ask/tell state over ``bounds`` (D, 2) drawing from ``rng``."""
        raise NotImplementedError  # pragma: no cover - interface

    def run(self, problem: Problem) -> None:
        st = self.start(problem.bounds, problem.rng)
        while not st.done:
            if st.population_size > problem.remaining:
                problem.message = (f"budget: generation {st.generation} not started "
                                   f"({problem.remaining} evaluations left)")
                return
            st.tell(problem.evaluate(st.ask()))
            problem.nit = st.generation
        problem.message = f"completed {st.generations_completed} generations"


IDENTIFIERS: dict[str, type[Identifier]] = {}
"""Registry of identifiers by name (see :func:`register_identifier`)."""


def register_identifier(cls: type[Identifier]) -> type[Identifier]:
    """Class decorator adding an :class:`Identifier` subclass to :data:`IDENTIFIERS`."""
    if not (isinstance(cls, type) and issubclass(cls, Identifier)) or not cls.name:
        raise ValueError("register_identifier needs an Identifier subclass with a name")
    IDENTIFIERS[cls.name] = cls
    return cls


def get_identifier(method: str | Identifier, **options: Any) -> Identifier:
    """An identifier instance by registered name (with options), or the instance itself."""
    if isinstance(method, Identifier):
        if options:
            raise ValueError("options cannot be given with an Identifier instance")
        return method
    if method not in IDENTIFIERS:
        raise ValueError(f"method must be one of {', '.join(sorted(IDENTIFIERS))}, got "
                         f"{method!r}")
    return IDENTIFIERS[method](**options)


def as_rng(rng: Any) -> np.random.Generator:
    """A numpy Generator from a Generator, an int seed, a SeedSequence or None."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, int | np.integer | np.random.SeedSequence):
        if isinstance(rng, int | np.integer) and (isinstance(rng, bool) or rng < 0):
            raise ValueError(f"rng seed must be a non-negative int, got {rng!r}")
        return np.random.default_rng(rng)
    raise ValueError(f"rng must be a numpy Generator, an int seed or None, got {rng!r}")


def minimize(fun: Callable[..., Any], bounds: Any, method: str | Identifier = "rcqga", *,
             budget: int | None = None, rng: Any = None,
             callback: Callable[[OptimizeResult], Any] | None = None,
             residuals: Callable[[np.ndarray], np.ndarray] | None = None,
             x0: Any = None, vectorized: bool = True,
             workers: Callable[..., Iterable[Any]] | None = None,
             gauss_newton: Callable[[np.ndarray], tuple[np.ndarray, ...]] | None = None,
             **options: Any) -> OptimizeResult:
    """Minimise ``fun`` over a box with a registered identifier.

    Parameters
    ----------
    fun : callable
        ``fun(X) -> (P,)`` for a population X (P, D) if ``vectorized`` (default), else
        ``fun(x) -> float``.
    bounds : array_like, shape (D, 2)
        (low, high) per dimension.
    method : str or Identifier
        A name in :data:`IDENTIFIERS` (``"rcqga"``, ``"qga"``, ``"ga"``, ``"cmaes"``, ``"de"``,
        ``"lsq"``, ``"random"``) or an instance.
    budget : int, optional
        Maximum number of evaluations (default: the method's, e.g. 45,090 for RCQGA).
    rng : Generator, int or None
        Source of every random draw; the same seed gives the same result.
    callback : callable, optional
        ``callback(intermediate_result)`` after every batch; return True to stop.
    residuals : callable, optional
        Residual vectors (for ``"lsq"`` and polishing).
    x0 : array_like, optional
        A starting point (methods that use one).
    gauss_newton : callable, optional
        Exact Gauss–Newton terms of ``residuals`` (see :class:`EvaluationCounter`); least
        squares then needs no finite differences.
    **options
        The method's options (its ``Options`` dataclass).

    Returns
    -------
    OptimizeResult
        ``x, fun, nfev, nit, success, message, method, wall_time, history`` (best cost after
        every evaluation and every generation), ``initial_best`` (best of the first batch).
    """
    ident = get_identifier(method, **options)
    b = np.asarray(bounds, dtype=float)
    if b.ndim != 2 or b.shape[1] != 2 or not np.all(np.isfinite(b)) or np.any(b[:, 0] >= b[:, 1]):
        raise ValueError(f"bounds must be a (D, 2) array of finite (low, high) with low < high, "
                         f"got {b.tolist()}")
    budget = ident.default_budget() if budget is None else budget
    counter = EvaluationCounter(fun, budget, residuals=residuals, vectorized=vectorized,
                                workers=workers, callback=callback, gauss_newton=gauss_newton)
    x0a = None if x0 is None else np.clip(np.asarray(x0, dtype=float).reshape(-1), b[:, 0],
                                          b[:, 1])
    problem = Problem(counter, b, as_rng(rng), x0a)
    t0 = time.perf_counter()
    status = "completed"
    try:
        ident.run(problem)
    except BudgetExhausted:
        status = "budget exhausted"
    except StopIdentification:
        status = "stopped by callback"
    wall = time.perf_counter() - t0
    if counter.stopped_by_callback:
        status = "stopped by callback"
    if counter.best_x is None:
        raise ValueError(f"method {ident.name!r} made no evaluation within the budget "
                         f"({budget})")
    message = problem.message or status
    return OptimizeResult(
        x=counter.best_x.copy(), fun=counter.best_f, nfev=counter.n_evals,
        nit=problem.nit or counter.n_batches, success=bool(np.isfinite(counter.best_f)),
        status=status, message=message, method=ident.name, options=ident.options,
        budget=budget, wall_time=wall, history=counter.history(),
        initial_best=counter.first_batch_best, extra=problem.extra)


__all__ = ["IDENTIFIERS", "AskTellState", "BudgetExhausted", "EvaluationCounter", "Identifier",
           "PopulationIdentifier", "Problem", "StopIdentification", "as_rng", "get_identifier",
           "minimize", "register_identifier"]


@numba.njit(cache=True, nogil=True)
def _scan(f, best, want_run):  # pragma: no cover - compiled
    """(index, value) of the first minimum of the costs f (P,), non-finite ones counting as
    +inf, and (if ``want_run``) the best so far after each, starting from ``best``."""
    run = np.empty(f.size if want_run else 0)
    k, fk = 0, math.inf
    for i in range(f.size):
        v = f[i] if math.isfinite(f[i]) else math.inf
        if v < fk:
            k, fk = i, v
        if want_run:
            best = min(best, v)
            run[i] = best
    return k, fk, run
