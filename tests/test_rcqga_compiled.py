"""RCQGA's compiled generation takes exactly the decisions of the numpy code it replaced.

:class:`_NumpyState` below is ``RCQGAState.tell``/``_breed``/``_logistic`` as they were written
in numpy before issue 13 round 4 compiled them. For every option combination, costs with ties,
infinities and NaN, and forced degenerate chaotic states, both states must hold the same
population, phases, chaos, best point and best cost bit for bit after every generation.
"""

import itertools
import math

import numpy as np
import pytest

from fatigue_sim.identification import RCQGAOptions
from fatigue_sim.identification.rcqga import RCQGAState

BOUNDS = np.array([[0.2, 2.5], [0.02, 0.6], [0.05, 1.0]])


class _NumpyState(RCQGAState):
    """The numpy generation (frozen reference)."""

    def _logistic(self):
        z = 4.0 * self.chaos * (1.0 - self.chaos)
        bad = (z <= 1e-9) | (z >= 1.0 - 1e-9) | (z == 0.25) | (z == 0.5) | (z == 0.75)
        if bad.any():
            z[bad] = self._fresh_chaos((int(bad.sum()),))
        self.chaos = z
        return z

    def tell(self, costs):
        o = self.opts
        N, n, D = self.shape
        J = np.asarray(costs, dtype=float).reshape(N, n)
        J = np.where(np.isfinite(J), J, np.inf)
        F = 1.0 / (J + o.eps)
        self.cost, self.fitness = J, F
        flat = int(np.argmin(J))
        if J.flat[flat] < self.best_cost:
            self.best_cost = float(J.flat[flat])
            self.best_x = self.x.reshape(-1, D)[flat].copy()
        if self.generation >= o.gen_max:
            self.done = True
            return
        self.generation += 1
        self._breed(J, F)

    def _breed(self, J, F):
        o = self.opts
        N, n, D = self.shape
        rows = np.arange(N)
        ib = np.argmax(F, axis=1)
        if o.guide == "global":
            g = np.unravel_index(int(np.argmax(F)), F.shape)
            Bx = np.broadcast_to(self.x[g], (N, D))
            Bt = np.broadcast_to(self.theta[g], (N, D))
            FB = np.full(N, F[g])
        else:
            Bx = self.x[rows, ib]
            Bt = self.theta[rows, ib]
            FB = F[rows, ib]
        order = np.argsort(-F, axis=1, kind="stable")
        rank = np.empty_like(order)
        np.put_along_axis(rank, order, np.arange(n)[None, :].repeat(N, 0), axis=1)
        if o.weaker == "bottom_half":
            weak = rank >= n - n // 2
        elif o.weaker == "below_mean":
            weak = F < F.mean(axis=1, keepdims=True)
        else:
            weak = rank > 0
        is_best = np.zeros((N, n), dtype=bool)
        is_best[rows, ib] = True
        if o.guide == "global":
            is_best = np.zeros((N, n), dtype=bool)
            is_best[np.unravel_index(int(np.argmax(F)), F.shape)] = True
        weak &= ~is_best
        dth = self.theta - Bt[:, None, :]
        c2 = np.cos(dth) ** 2
        s2 = np.sin(dth) ** 2
        x_new = Bx[:, None, :] * c2 + self.x * s2
        cross = ~is_best if o.mutate == "after_crossover" else (~is_best & ~weak)
        x = np.where(cross[..., None], x_new, self.x)
        x = np.clip(x, self.lower, self.lower + self.width)
        theta = np.where(cross[..., None], self._encode(x), self.theta)
        C = self._logistic()
        amp = self.step_size(self.generation) * np.exp((FB[:, None] - F) / FB[:, None])
        rot = amp[..., None] * (2.0 * C - 1.0)
        theta = np.where(weak[..., None], np.clip(theta + rot, 0.0, math.pi / 2), theta)
        x = np.where(weak[..., None], self._decode(theta), x)
        if o.migration_period and self.generation % o.migration_period == 0:
            g = np.unravel_index(int(np.argmax(F)), F.shape)
            gx, gt = self.x[g].copy(), self.theta[g].copy()
            iw = np.argmin(F, axis=1)
            for k in range(N):
                if k != g[0] or iw[k] != g[1]:
                    x[k, iw[k]] = gx
                    theta[k, iw[k]] = gt
        self.x = x
        self.theta = theta


def _costs(X, gen, rng):
    """A rugged cost with ties (rounded), a few inf and NaN (failed replays)."""
    c = ((X[:, 0] - 1.3) ** 2 + 4 * (X[:, 1] - 0.1) ** 2 + np.sin(9 * X[:, 2]) ** 2)
    c = np.round(c, 2 if gen % 3 == 0 else 12)
    bad = rng.random(c.size)
    c[bad < 0.03] = np.inf
    c[(bad >= 0.03) & (bad < 0.05)] = np.nan
    return c


def _same(a, b):
    return np.asarray(a).tobytes() == np.asarray(b).tobytes()


OPTIONS = [dict(zip(("guide", "weaker", "mutate", "encoding", "migration_period"), v))
           for v in itertools.product(("niche", "global"),
                                      ("all_but_best", "bottom_half", "below_mean"),
                                      ("after_crossover", "instead"), ("sin2", "paper"), (0, 3))]


@pytest.mark.parametrize("opts", OPTIONS, ids=lambda d: "-".join(map(str, d.values())))
def test_compiled_generation_is_the_numpy_generation(opts):
    o = RCQGAOptions(n=5, niches=4, gen_max=30, **opts)
    new = RCQGAState(o, BOUNDS, np.random.default_rng(11))
    ref = _NumpyState(o, BOUNDS, np.random.default_rng(11))
    crng = np.random.default_rng(3)
    for gen in range(o.gen_max + 1):
        assert _same(new.ask(), ref.ask())
        if gen in (4, 9):  # degenerate chaotic states: redrawn from the rng in both
            for st in (new, ref):
                st.chaos[0, 0, 0], st.chaos[1, 2, 1], st.chaos[2, 1, 2] = 0.5, 0.25, 1e-12
        c = _costs(new.ask(), gen, crng)
        new.tell(c.copy())
        ref.tell(c.copy())
        for f in ("x", "theta", "chaos", "cost", "fitness", "best_x"):
            assert _same(getattr(new, f), getattr(ref, f)), (gen, f)
        assert new.best_cost == ref.best_cost and new.done == ref.done
    assert new.done
