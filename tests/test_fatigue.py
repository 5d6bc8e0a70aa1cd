"""Synthetic ground truth of DESIGN.md §3.4: distributions, redraw rates, qualitative effects."""

import functools
import math

import numpy as np
import pytest
from scipy import stats

from fatigue_sim.analysis import min_stable_preview_table
from fatigue_sim.fatigue import (
    LEVELS,
    PROFILES,
    FatigueModel,
    episode_top_speed,
    sample_driver_params,
    typical_params,
)
from fatigue_sim.road import Road
from fatigue_sim.vehicle import vehicle_variants

KINDS = ("gentle", "large_curvature")


@functools.lru_cache
def top_speed(kind):
    return episode_top_speed(Road.preset(kind, seed=0), 60.0)


@pytest.mark.parametrize("vehicle", vehicle_variants(), ids=lambda v: v.name)
def test_redraw_rate_and_effects_in_every_cell(vehicle):
    means = {}
    for level in LEVELS:
        for profile in PROFILES:
            for kind in KINDS:
                smp = sample_driver_params(level, profile, kind, vehicle, top_speed(kind), n=300,
                                           rng=np.random.default_rng(17))
                assert smp.n == 300
                assert smp.redraw_rate <= 0.20, (level, profile, kind, smp.redraw_rate)
                assert sum(smp.rejected_by.values()) == int(smp.redraws.sum())
                assert np.all(smp.margin >= 1.15)
                means[level, profile, kind] = (smp.Tp.mean(), smp.td.mean(), smp.td.std())
    for level in LEVELS:
        for profile in PROFILES:
            # a shorter preview on large-curvature roads than on gentle ones, same driver
            assert means[level, profile, "large_curvature"][0] < means[level, profile, "gentle"][0]
    for profile in PROFILES:
        for kind in KINDS:
            td_mean = [means[lv, profile, kind][1] for lv in LEVELS]
            td_sd = [means[lv, profile, kind][2] for lv in LEVELS]
            assert td_mean[0] < td_mean[1] < td_mean[2]  # larger t_d with fatigue
            assert td_sd[0] < td_sd[1] < td_sd[2]  # and more spread


def _truncnorm(mean, sd, lo, hi):
    return stats.truncnorm((lo - mean) / sd, (hi - mean) / sd, loc=mean, scale=sd)


@pytest.mark.parametrize("level,profile,kind", [("moderate", "novice", "large_curvature"),
                                                ("slight", "skilled", "gentle"),
                                                ("none", "average", "gentle")])
def test_marginals_follow_the_configured_truncated_normals(level, profile, kind):
    model = FatigueModel()
    lev, prof = model.levels[level], model.profiles[profile]
    u = top_speed(kind)
    smp = sample_driver_params(level, profile, kind, None, u, n=4000, rng=123)
    lc = kind == "large_curvature"
    th = _truncnorm(lev.Th_mean + prof.Th, lev.Th_sd, 0.05, 0.30)
    td = _truncnorm(lev.td_mean + prof.td + (0.03 if lc else 0.0), lev.td_sd, 0.05, 0.60)
    f = 0.9 if lc else 1.0
    mg = _truncnorm(f * (lev.margin_mean + prof.margin), f * lev.margin_sd, 1.15, np.inf)
    for values, dist in ((smp.Th, th), (smp.td, td), (smp.margin, mg)):
        assert stats.kstest(values, dist.cdf).pvalue > 0.01
    # T_p is the margin over the loop's own limit at the episode's top speed
    table = min_stable_preview_table(None, 0.01)
    np.testing.assert_allclose(smp.Tp, smp.margin * table(smp.Th, smp.td, u), rtol=1e-12)
    expected_noise = math.radians(lev.noise_deg * prof.noise_factor)
    np.testing.assert_allclose(smp.noise_std, expected_noise)
    # the redraw rate matches the margin floor's tail probability (other rejections are rare)
    p_floor = stats.norm.cdf(1.15, f * (lev.margin_mean + prof.margin), f * lev.margin_sd)
    rate = smp.rejected_by["margin_floor"] / (smp.n + smp.redraws.sum())
    assert rate == pytest.approx(p_floor, abs=0.02)


def test_reproducible_and_independent_of_dt_scaling():
    a = sample_driver_params("slight", "average", "gentle", None, 30.0, n=50, rng=5)
    b = sample_driver_params("slight", "average", "gentle", None, 30.0, n=50, rng=5)
    c = sample_driver_params("slight", "average", "gentle", None, 30.0, n=50, rng=6)
    np.testing.assert_array_equal(a.Tp, b.Tp)
    assert not np.array_equal(a.Tp, c.Tp)
    d = sample_driver_params("slight", "average", "gentle", None, 30.0, n=50, rng=5, dt=0.02)
    np.testing.assert_allclose(d.noise_std, a.noise_std * math.sqrt(0.5))
    assert [p.Tp for p in a.params()] == a.Tp.tolist()


def test_typical_params_and_bad_input():
    p = typical_params("moderate", "large_curvature", u_max=top_speed("large_curvature"))
    assert p.td == pytest.approx(0.33) and p.Th == pytest.approx(0.15)
    assert 1.0 < p.Tp < 2.0
    with pytest.raises(ValueError, match="level"):
        sample_driver_params("exhausted")
    with pytest.raises(ValueError, match="profile"):
        sample_driver_params("none", "reckless")
    with pytest.raises(ValueError, match="road_kind"):
        sample_driver_params("none", "average", "icy")
    with pytest.raises(ValueError, match="u_max"):
        sample_driver_params("none", u_max=80.0)
    with pytest.raises(ValueError, match="n must be"):
        sample_driver_params("none", n=-1)


def test_section_parameters_share_one_draw():
    from fatigue_sim.fatigue import sample_section_driver_params

    g, lc = sample_section_driver_params("slight", "novice", None, (30.0, 20.0), n=200, rng=4)
    np.testing.assert_array_equal(g.Th, lc.Th)
    np.testing.assert_allclose(lc.td, g.td + 0.03, rtol=0, atol=1e-15)
    np.testing.assert_allclose(lc.margin, 0.9 * g.margin, rtol=1e-15)
    np.testing.assert_array_equal(g.redraws, lc.redraws)
    assert np.all(lc.margin >= 1.15) and np.all(g.margin >= 1.15)
