"""The ground truth in episodes.parquet: DESIGN.md §3.4 distributions and honest redraw counts."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy import stats

from fatigue_sim import dataset as D
from fatigue_sim import seeding
from fatigue_sim.analysis import min_stable_preview_table
from fatigue_sim.campaign import CampaignSpec, RoadSpec

# 18 cells (3 profiles x 3 levels x 2 road kinds) x 150 draws; short episodes: the truth is the
# point here, not the trajectories. Fixed seed: the test is deterministic.
STAT = CampaignSpec(name="stat", seed=20150, vehicles=("default",), repetitions=150,
                    duration=0.5, episodes_per_part=450, roads=RoadSpec(distinct=False))


@pytest.fixture(scope="module")
def stat(tmp_path_factory):
    out = tmp_path_factory.mktemp("stat") / "ds"
    D.generate(STAT, out, workers=1, progress=False)
    eps = pq.read_table(out / "episodes.parquet")
    cols = {c: eps.column(c).to_numpy(zero_copy_only=False) for c in eps.column_names}
    return cols, json.loads((out / "manifest.json").read_text())


def _cell_law(level: str, profile: str, kind: str, *, road_effect: bool = True,
              profile_shift: bool = True) -> dict[str, tuple[float, float, float, float]]:
    """(mean, sd, low, high) of margin, Th and td for one cell, as DESIGN.md §3.4 configures."""
    fm = STAT.fatigue
    lev = fm.levels[level]
    prof = fm.profiles[profile] if profile_shift else fm.profiles["average"]
    lc = road_effect and kind == "large_curvature"
    f = fm.large_curvature_margin_factor if lc else 1.0
    return {
        "margin": ((lev.margin_mean + prof.margin) * f, lev.margin_sd * f, fm.margin_floor,
                   math.inf),
        "Th": (lev.Th_mean + prof.Th, lev.Th_sd, *fm.Th_bounds),
        "td": (lev.td_mean + prof.td + (fm.large_curvature_td_shift if lc else 0.0),
               lev.td_sd, *fm.td_bounds),
    }


def _pit(cols, name: str, **law_kw) -> tuple[np.ndarray, list[float]]:
    """Probability integral transform of column ``name`` under each cell's truncated normal;
    returns the pooled values and the per-cell KS p-values."""
    u = np.empty(len(cols["episode_id"]))
    pvals = []
    for level in STAT.levels:
        for profile in STAT.profiles:
            for kind in STAT.road_kinds:
                m = ((cols["level"] == level) & (cols["profile"] == profile)
                     & (cols["road_kind"] == kind))
                mu, sd, lo, hi = _cell_law(level, profile, kind, **law_kw)[name]
                law = stats.truncnorm((lo - mu) / sd, (hi - mu) / sd, loc=mu, scale=sd)
                u[m] = law.cdf(cols[name][m])
                pvals.append(stats.kstest(u[m], "uniform").pvalue)
    return u, pvals


def test_true_parameters_follow_the_configured_truncated_normals(stat):
    cols, _ = stat
    assert len(cols["episode_id"]) == STAT.n_episodes == 2700
    # every rejection was a box constraint, so accepted draws are independent truncated normals
    assert cols["rejected_preview"].sum() == 0
    n_tests = 3 * 18
    for name in ("margin", "Th", "td"):
        u, pvals = _pit(cols, name)
        assert min(pvals) > 0.01 / n_tests, (name, min(pvals))  # Bonferroni, family 1 %
        assert stats.kstest(u, "uniform").pvalue > 1e-3, name  # pooled: 2700 draws
    # at the same level the pooled test rejects a slightly wrong law: without the road effect
    # on t_d (+0.03 s on large-curvature roads) or the profile shifts of T_h (+-0.01 s)
    u_td, _ = _pit(cols, "td", road_effect=False)
    lc = cols["road_kind"] == "large_curvature"
    assert stats.kstest(u_td[lc], "uniform").pvalue < 1e-3
    u_th, _ = _pit(cols, "Th", profile_shift=False)
    assert stats.kstest(u_th, "uniform").pvalue < 1e-3


def test_preview_time_and_noise_are_derived_as_configured(stat):
    cols, _ = stat
    table = min_stable_preview_table(STAT.vehicles[0], STAT.dt)
    tpm = table(cols["Th"], cols["td"], cols["u_max"])
    np.testing.assert_allclose(cols["tp_min"], tpm, rtol=1e-12)
    np.testing.assert_allclose(cols["Tp"], cols["margin"] * cols["tp_min"], rtol=1e-15)
    fm = STAT.fatigue
    for level in STAT.levels:
        for profile in STAT.profiles:
            m = (cols["level"] == level) & (cols["profile"] == profile)
            want = math.radians(fm.levels[level].noise_deg * fm.profiles[profile].noise_factor)
            assert np.all(cols["noise_std"][m] == want)
    # the paper's qualitative effects (DESIGN.md §3.4)
    td = {lv: cols["td"][cols["level"] == lv] for lv in STAT.levels}
    assert np.mean(td["none"]) < np.mean(td["slight"]) < np.mean(td["moderate"])
    assert np.std(td["none"]) < np.std(td["slight"]) < np.std(td["moderate"])
    for level in STAT.levels:
        for profile in STAT.profiles:
            m = (cols["level"] == level) & (cols["profile"] == profile)
            g = cols["Tp"][m & (cols["road_kind"] == "gentle")]
            lc = cols["Tp"][m & (cols["road_kind"] == "large_curvature")]
            assert np.mean(lc) < np.mean(g), (level, profile)


def test_redraw_counts_are_what_was_drawn(stat):
    """Replay each episode's parameter stream: the recorded redraw count is the number of draws
    (rows of (margin, Th, td) standard normals) rejected before the accepted one."""
    cols, manifest = stat
    fm = STAT.fatigue
    table = min_stable_preview_table(STAT.vehicles[0], STAT.dt)
    lo_tp, hi_tp = STAT.preview.tp_range
    reasons = np.zeros((len(cols["episode_id"]), 3), dtype=int)
    for i in range(len(cols["episode_id"])):
        level, profile, kind = cols["level"][i], cols["profile"][i], cols["road_kind"][i]
        lev, prof = fm.levels[level], fm.profiles[profile]
        ss = np.random.SeedSequence(STAT.seed, spawn_key=tuple(cols["seed_spawn_key"][i]))
        z = seeding.stream(ss, seeding.PARAMETERS).standard_normal((64, 3))
        m = lev.margin_mean + lev.margin_sd * z[:, 0] + prof.margin
        Th = lev.Th_mean + lev.Th_sd * z[:, 1] + prof.Th
        td = lev.td_mean + lev.td_sd * z[:, 2] + prof.td
        if kind == "large_curvature":
            m = m * fm.large_curvature_margin_factor
            td = td + fm.large_curvature_td_shift
        ok_th = (Th >= fm.Th_bounds[0]) & (Th <= fm.Th_bounds[1])
        ok_td = (td >= fm.td_bounds[0]) & (td <= fm.td_bounds[1])
        ok_m = m >= fm.margin_floor
        ok = ok_th & ok_td & ok_m
        first = int(np.flatnonzero(ok)[0])
        tp = m[first] * float(table(Th[first], td[first], cols["u_max"][i]))
        assert lo_tp <= tp <= hi_tp
        assert cols["redraws"][i] == first, i
        assert (m[first], Th[first], td[first]) == (cols["margin"][i], cols["Th"][i],
                                                     cols["td"][i])
        rej = slice(0, first)
        reasons[i] = [(~ok_th[rej]).sum(), (ok_th[rej] & ~ok_td[rej]).sum(),
                      (ok_th[rej] & ok_td[rej] & ~ok_m[rej]).sum()]
    np.testing.assert_array_equal(reasons[:, 0], cols["rejected_Th"])
    np.testing.assert_array_equal(reasons[:, 1], cols["rejected_td"])
    np.testing.assert_array_equal(reasons[:, 2], cols["rejected_margin"])
    # the manifest's per-cell rates are rejected / (rejected + accepted) of exactly these draws
    cells = manifest["redraw_rates"]
    assert len(cells) == STAT.n_cells
    for c in cells:
        m = ((cols["level"] == c["level"]) & (cols["profile"] == c["profile"])
             & (cols["road_kind"] == c["road_kind"]) & (cols["vehicle"] == c["vehicle"]))
        r = int(cols["redraws"][m].sum())
        assert c["accepted"] == int(m.sum()) == STAT.repetitions
        assert c["redraws"] == r and c["redraw_rate"] == r / (r + STAT.repetitions)
        assert c["rejected_by"]["margin"] == int(cols["rejected_margin"][m].sum())
        # DESIGN.md §3.4: every cell's redraw rate stays <= 20 % (here from 150 draws)
        assert c["redraw_rate"] <= fm.max_redraw_rate, c
    assert manifest["totals"]["redraws"] == int(cols["redraws"].sum()) > 0


def test_pooled_redraw_rates(stat):
    cols, manifest = stat
    pooled = manifest["redraw_rates_pooled_over_vehicles"]
    assert len(pooled) == 3 * 3 * 2
    for c in pooled:
        m = ((cols["level"] == c["level"]) & (cols["profile"] == c["profile"])
             & (cols["road_kind"] == c["road_kind"]))
        r = int(cols["redraws"][m].sum())
        assert (c["accepted"], c["redraws"]) == (int(m.sum()), r)
    assert manifest["totals"]["max_pooled_redraw_rate"] == max(c["redraw_rate"]
                                                               for c in pooled)
