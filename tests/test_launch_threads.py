"""Small batches run without a parallel region; the thread count never changes results."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from fatigue_sim import DriverParams, Road, VehicleParams, simulate
from fatigue_sim import _kernels as K

P = DriverParams(1.4, 0.12, 0.25, 0.005)


@pytest.fixture(scope="module")
def road():
    return Road.preset("paper", seed=0)


def test_launch_threads_rule():
    avail = numba.get_num_threads()
    assert K.launch_threads(6000, 1) == 1  # one 60-s episode: no team
    assert K.launch_threads(K.PARALLEL_MIN_STEPS - 1, 100) == 1
    assert K.launch_threads(10**9, 1) == 1  # never more threads than rows
    assert K.launch_threads(10**9, 10**6) == avail
    assert K.launch_threads(2 * K.PARALLEL_MIN_STEPS, 10**6) == min(avail, 2)


def test_one_episode_launches_one_thread(monkeypatch, road):
    """One 60-s episode runs the serial kernel in the calling thread (no parallel region)."""
    seen = []

    def spy(name, orig):
        def run(*args):
            seen.append((name, numba.get_num_threads()))
            return orig(*args)
        return run

    monkeypatch.setattr(K, "closed_loop_serial", spy("serial", K.closed_loop_serial))
    monkeypatch.setattr(K, "closed_loop_parallel", spy("parallel", K.closed_loop_parallel))
    before = numba.get_num_threads()
    simulate(road, VehicleParams(), P, duration=20.0, seed=1)
    assert [name for name, _ in seen] == ["serial"]
    assert numba.get_num_threads() == before  # unchanged


def test_large_batch_launches_a_team(monkeypatch, road):
    """A batch above the crossover runs the parallel kernel on launch_threads' count."""
    seen = []
    orig = K.closed_loop_parallel

    def spy(*args):
        seen.append(numba.get_num_threads())
        return orig(*args)

    monkeypatch.setattr(K, "closed_loop_parallel", spy)
    monkeypatch.setattr(K, "PARALLEL_MIN_STEPS", 100)
    drivers = [P] * 2
    before = numba.get_num_threads()
    simulate(road, VehicleParams(), drivers, duration=5.0, seed=[1, 2])
    assert seen == ([min(before, 2)] if before > 1 else [])
    assert numba.get_num_threads() == before  # restored


def test_results_do_not_depend_on_the_thread_count(monkeypatch, road):
    """The same batch with a forced team of every thread and with one thread: bit-identical,
    and each row equals its single episode (which runs on one thread)."""
    drivers = [DriverParams(1.2 + 0.1 * i, 0.1, 0.2 + 0.02 * i, 0.004) for i in range(4)]
    monkeypatch.setattr(K, "PARALLEL_MIN_STEPS", 1)
    many = simulate(road, VehicleParams(), drivers, duration=15.0, seed=[5, 6, 7, 8])
    monkeypatch.setattr(K, "PARALLEL_MIN_STEPS", 10**15)
    one = simulate(road, VehicleParams(), drivers, duration=15.0, seed=[5, 6, 7, 8])
    for name in ("s", "y", "ydot", "yddot", "delta_sw", "X", "Y", "psi", "v", "r", "section"):
        assert getattr(many, name).tobytes() == getattr(one, name).tobytes(), name
    single = simulate(road, VehicleParams(), drivers[2], duration=15.0, seed=7)
    assert np.array_equal(single.y, many.y[2]) and np.array_equal(single.delta_sw,
                                                                   many.delta_sw[2])


@pytest.mark.parametrize("forced_team", [False, True])
def test_pairs_of_episodes_equal_single_episodes(monkeypatch, forced_team):
    """Batches run two episodes per loop (``closed_loop_pair``); every row equals its episode
    run alone (``closed_loop_episode``) bit for bit, also when one of a pair freezes before,
    after or at the same step as the other, and for the odd episode of an odd batch."""
    road = Road.preset("large_curvature", seed=1)
    ok = [DriverParams(1.3, 0.12, 0.25, 0.01), DriverParams(1.1, 0.2, 0.35, 0.0)]
    bad = [DriverParams(0.4, 0.3, 0.6, 0.0), DriverParams(0.45, 0.25, 0.55, 0.01)]
    # pairs: first freezes, second freezes, both at different steps, both at the same step;
    # then the odd one
    drivers = [bad[0], ok[0], ok[1], bad[1], bad[0], bad[1], bad[0], bad[0], ok[0]]
    seeds = [10, 11, 12, 13, 14, 15, 20, 20, 16]
    monkeypatch.setattr(K, "PARALLEL_MIN_STEPS", 1 if forced_team else 10**15)
    batch = simulate(road, VehicleParams(), drivers, duration=30.0, seed=seeds)
    div = np.asarray(batch.diverged_at)
    assert (div[[0, 3, 4, 5, 6, 7]] >= 0).all() and (div[[1, 2, 8]] < 0).all()
    assert div[4] != div[5] and div[6] == div[7]
    for b, (d, sd) in enumerate(zip(drivers, seeds)):
        one = simulate(road, VehicleParams(), d, duration=30.0, seed=sd)
        assert int(np.asarray(one.diverged_at)) == div[b]
        for name in ("s", "y", "ydot", "yddot", "delta_sw", "X", "Y", "psi", "v", "r",
                     "section"):
            assert getattr(one, name).tobytes() == getattr(batch, name)[b].tobytes(), (b, name)
