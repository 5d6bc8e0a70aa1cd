"""RCQGA: the paper's real-coded chaotic quantum-inspired genetic algorithm (Zhao 2015 §4).

Gene j of individual i carries a real value x_ij ∈ [a_j, b_j] and a phase θ_ij ∈ [0, π/2]:
x = a + (b − a) sin²θ, θ = arcsin(sqrt((x − a)/(b − a))) (**choice**, DESIGN.md §4: the squared
amplitude is the probability, as for a qubit; the paper's literal eq. 8, x = a + (b − a) sin θ, is
``encoding="paper"``). The population is split into ``niches`` sub-populations of ``n``; niche k
starts uniformly in the probability slice [k/N_iche + δ, (k+1)/N_iche + δ] ∩ [0, 1] of every gene
(eq. 9). Each generation, in each niche with best individual B (phase θ_B, fitness F_B):

1. crossover towards B (eq. 10–11): x ← B cos²Δθ + x sin²Δθ with Δθ = θ − θ_B, per gene; the
   phase follows from the new x;
2. chaotic rotation of the weaker individuals (eq. 12): Δθ = step·exp((F_B − F_i)/F_B)·(2C − 1),
   C from the logistic map z ← 4z(1 − z) (one chaotic state per individual and gene); phases
   clipped to [0, π/2];
3. every ``migration_period`` generations the global best migrates into every niche, replacing
   its worst individual.

Fitness F = 1/(J + ε). Budget accounting (DESIGN.md §4): every evaluation counts, the initial
population included; a generation that would exceed the budget is not started; at the defaults
n_evals = 6·15·(500 + 1) = 45,090. B itself is unchanged by (1) and never "weaker", so each
niche is elitist; it is re-evaluated each generation like every member (that is the paper's
accounting).

Details the paper leaves open are options with documented defaults (:class:`RCQGAOptions`): the
base step and its schedule, what counts as "weaker", whether weaker individuals are rotated after
or instead of the crossover, the migration period, the guide (niche or global best), the
initialisation of the genes of one individual (the paper's diagonal slices or independently
shuffled slices) and ε.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .._validate import check_choice, check_int, check_scalar
from .base import PopulationIdentifier, register_identifier

ENCODINGS = ("sin2", "paper")
SCHEDULES = ("geometric", "linear", "constant")
WEAKER = ("all_but_best", "bottom_half", "below_mean")
MUTATE = ("after_crossover", "instead")
GUIDES = ("niche", "global")
INITS = ("diagonal", "shuffled")


@dataclass(frozen=True)
class RCQGAOptions:
    """Settings of :class:`RCQGA` (paper values where the paper gives them).

    Parameters
    ----------
    n : int
        Individuals per niche (paper: 6).
    niches : int
        Number of niches N_iche (paper: 15).
    gen_max : int
        Generations after the initial one (paper: 500).
    delta : float
        The limit probability δ of eq. 9 (paper: 0.017).
    encoding : {"sin2", "paper"}
        x = a + (b − a) sin²θ (default) or the paper's literal x = a + (b − a) sin θ.
    step, step_final : float
        Base rotation step of eq. 12 [rad] at the first and the last generation (defaults 0.05π
        and 0.0005π: from 5 % of the phase range to the ~0.1 % resolution wanted of the estimate).
    schedule : {"geometric", "linear", "constant"}
        How the step goes from ``step`` to ``step_final`` over ``gen_max`` generations.
    weaker : {"all_but_best", "bottom_half", "below_mean"}
        Which individuals of a niche get the chaotic rotation: every one weaker than the niche
        best (default), the worse half by rank, or those with fitness below the niche mean.
        With "bottom_half" the other non-best members are pulled almost onto B by the crossover
        and re-evaluated as near-copies; measured on roads other than the tests' (docs/
        design-notes.md), "all_but_best" reached the 10³ cost reduction in 32/32 runs against
        30/32, with a median reduction of 10^5.1 against 10^4.6.
    mutate : {"after_crossover", "instead"}
        Rotate the weaker individuals after their crossover (default) or instead of it.
    migration_period : int
        Generations between migrations of the global best (default 10; 0 = never).
    guide : {"niche", "global"}
        Crossover towards the niche best (default) or the global best.
    init : {"diagonal", "shuffled"}
        Every gene of niche k in slice k (the paper's eq. 9, default), or each gene's slice
        index permuted independently across niches.
    eps : float
        ε in the fitness 1/(J + ε) (default 1e-15).
    """

    n: int = 6
    niches: int = 15
    gen_max: int = 500
    delta: float = 0.017
    encoding: str = "sin2"
    step: float = 0.05 * math.pi
    step_final: float = 0.0005 * math.pi
    schedule: str = "geometric"
    weaker: str = "all_but_best"
    mutate: str = "after_crossover"
    migration_period: int = 10
    guide: str = "niche"
    init: str = "diagonal"
    eps: float = 1e-15

    def __post_init__(self) -> None:
        check_int("n", self.n, 2, 10_000)
        check_int("niches", self.niches, 1, 10_000)
        check_int("gen_max", self.gen_max, 0, 10_000_000)
        check_scalar("delta", self.delta, 0.0, 1.0, hi_open=True)
        check_choice("encoding", self.encoding, ENCODINGS)
        check_scalar("step", self.step, 0.0, math.pi / 2)
        check_scalar("step_final", self.step_final, 0.0, math.pi / 2)
        if self.schedule == "geometric" and (self.step <= 0 or self.step_final <= 0):
            raise ValueError("step and step_final must be > 0 for schedule='geometric'")
        check_choice("schedule", self.schedule, SCHEDULES)
        check_choice("weaker", self.weaker, WEAKER)
        check_choice("mutate", self.mutate, MUTATE)
        check_int("migration_period", self.migration_period, 0, 10_000_000)
        check_choice("guide", self.guide, GUIDES)
        check_choice("init", self.init, INITS)
        check_scalar("eps", self.eps, 0.0, 1.0, lo_open=True)


class RCQGAState:
    """Ask/tell state of one RCQGA run (like pycma's ``CMAEvolutionStrategy``).

    ``ask()`` returns the current population (niches·n, D); ``tell(costs)`` takes its costs and
    breeds the next generation. ``done`` is True after the last generation's ``tell``.
    """

    def __init__(self, opts: RCQGAOptions, bounds: np.ndarray, rng: np.random.Generator) -> None:
        self.opts = opts
        self.lower = bounds[:, 0].astype(float)
        self.width = (bounds[:, 1] - bounds[:, 0]).astype(float)
        self.rng = rng
        N, n, D = opts.niches, opts.n, bounds.shape[0]
        self.shape = (N, n, D)
        k = np.arange(N)
        lo = np.minimum(k / N + opts.delta, 1.0)
        hi = np.minimum((k + 1) / N + opts.delta, 1.0)
        if opts.init == "diagonal":
            slot = np.broadcast_to(k[:, None, None], self.shape)
        else:
            slot = np.stack([rng.permutation(N) for _ in range(D)], axis=-1)[:, None, :]
            slot = np.broadcast_to(slot, self.shape)
        p = lo[slot] + (hi[slot] - lo[slot]) * rng.random(self.shape)
        self.theta = self._phase_from_prob(p)
        self.x = self._decode(self.theta)
        self.chaos = self._fresh_chaos(self.shape)
        self.generation = 0
        self.fitness: np.ndarray | None = None
        self.cost: np.ndarray | None = None
        self.best_x: np.ndarray | None = None
        self.best_cost = math.inf
        self.done = opts.gen_max < 0

    @property
    def population_size(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def generations_completed(self) -> int:
        return self.generation

    # ---- encoding ---------------------------------------------------------------------------
    def _phase_from_prob(self, p: np.ndarray) -> np.ndarray:
        p = np.clip(p, 0.0, 1.0)
        return np.arcsin(np.sqrt(p)) if self.opts.encoding == "sin2" else np.arcsin(p)

    def _decode(self, theta: np.ndarray) -> np.ndarray:
        s = np.sin(theta)
        p = s * s if self.opts.encoding == "sin2" else s
        return self.lower + self.width * np.clip(p, 0.0, 1.0)

    def _encode(self, x: np.ndarray) -> np.ndarray:
        return self._phase_from_prob((x - self.lower) / self.width)

    def _fresh_chaos(self, shape: tuple[int, ...]) -> np.ndarray:
        return self.rng.uniform(0.05, 0.95, shape)

    def _logistic(self) -> np.ndarray:
        """Advance every chaotic state one logistic step z ← 4z(1 − z); reseed degenerate ones.

        In floating point the map can fall on its fixed points or on 0; such states (outside
        (1e-9, 1 − 1e-9) or at 0.25, 0.5, 0.75) are redrawn from the rng.
        """
        z, bad, nbad = _logistic_map(self.chaos)
        if nbad:
            z[bad] = self._fresh_chaos((int(bad.sum()),))
        self.chaos = z
        return z

    def step_size(self, g: int) -> float:
        """Base rotation step [rad] of generation g = 1..gen_max."""
        o = self.opts
        if o.schedule == "constant" or o.gen_max <= 1:
            return o.step
        f = (g - 1) / (o.gen_max - 1)
        if o.schedule == "linear":
            return o.step + (o.step_final - o.step) * f
        return o.step * (o.step_final / o.step) ** f

    # ---- ask / tell -------------------------------------------------------------------------
    def ask(self) -> np.ndarray:
        return self.x.reshape(-1, self.shape[2]).copy()

    def tell(self, costs: np.ndarray) -> None:
        o = self.opts
        N, n, D = self.shape
        J, F, flat = _fitness(np.ascontiguousarray(costs, dtype=float).reshape(N, n), o.eps)
        self.cost, self.fitness = J, F
        if J.flat[flat] < self.best_cost:
            self.best_cost = float(J.flat[flat])
            self.best_x = self.x.reshape(-1, D)[flat].copy()
        if self.generation >= o.gen_max:
            self.done = True
            return
        self.generation += 1
        self._breed(J, F)

    def _breed(self, J: np.ndarray, F: np.ndarray) -> None:
        # Elementwise arithmetic runs in the compiled steps below; every transcendental stays a
        # numpy call on a contiguous array, so each number is the one numpy's (SIMD) sin, cos,
        # arcsin and exp give (numba's libm calls differ from them in the last bit).
        o = self.opts
        glob = o.guide == "global"
        thr = F.mean(axis=1) if o.weaker == "below_mean" else F[:, 0]
        g, guide, weak, cross, dth, arg = _guides(F, self.theta, glob, WEAKER.index(o.weaker),
                                                  thr, o.mutate == "instead")
        # 1. crossover towards the guide (eq. 10-11)
        x, q = _crossover(np.cos(dth), np.sin(dth), self.x, guide, cross, self.lower,
                          self.width, o.encoding == "sin2")
        # 2. chaotic rotation of the weaker ones (eq. 12)
        C = self._logistic()
        theta = _rotate(self.theta, np.arcsin(q), cross, weak, C, np.exp(arg),
                        self.step_size(self.generation))
        # 3. (in the same step) every migration_period generations the global best replaces
        # the worst of every niche
        self.x = _decode_and_migrate(np.sin(theta), x, weak, self.lower, self.width,
                                     o.encoding == "sin2", self.x, self.theta, theta, F, g,
                                     bool(o.migration_period)
                                     and self.generation % o.migration_period == 0)
        self.theta = theta


# ------------------------------------------------------------------------------------------
# compiled steps of a generation (issue 13: ~60 small numpy calls per generation cost more
# than the arithmetic; each step is the numpy expression it replaces, operation for operation,
# without fastmath, so every bit is unchanged)
# ------------------------------------------------------------------------------------------
_STEP = {"cache": True, "nogil": True}


@njit(**_STEP)
def _fitness(J0, eps):
    """J with non-finite costs as inf, F = 1/(J + eps) and the flat index of the first min J."""
    N, n = J0.shape
    J = np.empty((N, n))
    F = np.empty((N, n))
    flat = 0
    for k in range(N):
        for i in range(n):
            v = J0[k, i]
            if not math.isfinite(v):
                v = math.inf
            J[k, i] = v
            F[k, i] = 1.0 / (v + eps)
            if v < J[flat // n, flat % n]:
                flat = k * n + i
    return J, F, flat


@njit(**_STEP)
def _guides(F, theta, glob, weaker, thr, instead):
    """The global best (first argmax of F), the guide (niche, member) of each niche, the
    weaker and crossing masks, θ − θ_guide and (F_guide − F) / F_guide.

    ``weaker``: 0 all but the niche's first best, 1 the worse half by stable rank of −F, 2 F
    below ``thr`` (the niche means). The guide is never weaker nor crossed.
    """
    N, n, D = theta.shape
    guide = np.empty((N, 2), dtype=np.int64)
    g0, g1 = 0, 0
    for k in range(N):
        for i in range(n):
            if F[k, i] > F[g0, g1]:
                g0, g1 = k, i
    weak = np.empty((N, n), dtype=np.bool_)
    cross = np.empty((N, n), dtype=np.bool_)
    dth = np.empty((N, n, D))
    arg = np.empty((N, n))
    for k in range(N):
        ib = 0
        for i in range(1, n):
            if F[k, i] > F[k, ib]:
                ib = i
        if glob:
            guide[k, 0], guide[k, 1] = g0, g1
        else:
            guide[k, 0], guide[k, 1] = k, ib
        for i in range(n):
            if weaker == 0:
                w = i != ib
            elif weaker == 1:
                rank = 0
                for j in range(n):
                    if F[k, j] > F[k, i] or (F[k, j] == F[k, i] and j < i):
                        rank += 1
                w = rank >= n - n // 2
            else:
                w = F[k, i] < thr[k]
            best = (g0 == k and g1 == i) if glob else i == ib
            w = w and not best
            weak[k, i] = w
            cross[k, i] = not best and not (instead and w)
            for d in range(D):
                dth[k, i, d] = theta[k, i, d] - theta[guide[k, 0], guide[k, 1], d]
        fb = F[guide[k, 0], guide[k, 1]]
        for i in range(n):
            arg[k, i] = (fb - F[k, i]) / fb
    return np.array([g0, g1]), guide, weak, cross, dth, arg


@njit(**_STEP)
def _crossover(c, s, x, guide, cross, lower, width, sin2):
    """Eq. 10-11 on the crossing individuals (clipped to the box) and sqrt(p) or p of the
    result, whose arcsin is the new phase."""
    N, n, D = x.shape
    xn = np.empty((N, n, D))
    q = np.empty((N, n, D))
    for k in range(N):
        for i in range(n):
            for d in range(D):
                v = x[k, i, d]
                if cross[k, i]:
                    c2 = c[k, i, d] * c[k, i, d]
                    s2 = s[k, i, d] * s[k, i, d]
                    v = x[guide[k, 0], guide[k, 1], d] * c2 + v * s2
                hi = lower[d] + width[d]
                v = min(max(v, lower[d]), hi)
                xn[k, i, d] = v
                p = min(max((v - lower[d]) / width[d], 0.0), 1.0)
                q[k, i, d] = np.sqrt(p) if sin2 else p
    return xn, q


@njit(**_STEP)
def _logistic_map(z):
    """One logistic step z ← 4z(1 − z) and its degenerate states (see ``RCQGAState._logistic``)."""
    out = np.empty_like(z)
    bad = np.empty(z.shape, dtype=np.bool_)
    nbad = 0
    for j in range(z.size):
        v = 4.0 * z.flat[j] * (1.0 - z.flat[j])
        out.flat[j] = v
        b = (v <= 1e-9) or (v >= 1.0 - 1e-9) or v == 0.25 or v == 0.5 or v == 0.75
        bad.flat[j] = b
        nbad += b
    return out, bad, nbad


@njit(**_STEP)
def _rotate(theta, theta_x, cross, weak, C, E, step):
    """Phases after the crossover (θ of the new x) and the chaotic rotation (eq. 12)."""
    N, n, D = theta.shape
    out = np.empty((N, n, D))
    for k in range(N):
        for i in range(n):
            amp = step * E[k, i]
            for d in range(D):
                t = theta_x[k, i, d] if cross[k, i] else theta[k, i, d]
                if weak[k, i]:
                    t = min(max(t + amp * (2.0 * C[k, i, d] - 1.0), 0.0), math.pi / 2)
                out[k, i, d] = t
    return out


@njit(**_STEP)
def _decode_and_migrate(s, x, weak, lower, width, sin2, x0, theta0, theta, F, g, migrate):
    """x of the rotated individuals from sin θ (the others keep x); then, if ``migrate``, the
    global best g of the old population (x0, theta0) replaces the first worst of every niche
    but its own (in x and, in place, theta)."""
    N, n, D = x.shape
    out = x.copy()
    for k in range(N):
        for i in range(n):
            if weak[k, i]:
                for d in range(D):
                    p = s[k, i, d] * s[k, i, d] if sin2 else s[k, i, d]
                    out[k, i, d] = lower[d] + width[d] * min(max(p, 0.0), 1.0)
    if migrate:
        for k in range(N):
            iw = 0
            for i in range(1, n):
                if F[k, i] < F[k, iw]:
                    iw = i
            if k != g[0] or iw != g[1]:
                for d in range(D):
                    out[k, iw, d] = x0[g[0], g[1], d]
                    theta[k, iw, d] = theta0[g[0], g[1], d]
    return out


@register_identifier
class RCQGA(PopulationIdentifier):
    """The paper's RCQGA (see the module docstring); options in :class:`RCQGAOptions`."""

    name = "rcqga"
    Options = RCQGAOptions

    def default_budget(self) -> int:
        o = self.options
        return o.n * o.niches * (o.gen_max + 1)

    def start(self, bounds: np.ndarray, rng: np.random.Generator) -> RCQGAState:
        """A fresh ask/tell state."""
        return RCQGAState(self.options, np.asarray(bounds, dtype=float), rng)


__all__ = ["RCQGA", "RCQGAOptions", "RCQGAState"]
