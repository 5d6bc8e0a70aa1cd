"""The reproduce report's tracking section (issue 12): statistics, scores, reuse, the hook."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.stats

from fatigue_sim.reproduce import tracking as rt

TINY = rt.TrackingSettings(onset_drives=1, null_drives=1, minutes=5.0, onset=(0.6, 0.7),
                           width=(30.0, 60.0), window=20.0, step=10.0, baseline=60.0,
                           windows=(20.0,), retest_rates=(5.0,), calibration_hours=50.0,
                           n_boot=200, seed=3)


@pytest.mark.parametrize(("k", "n"), [(0, 7), (3, 7), (7, 7), (12, 40)])
def test_clopper_pearson_matches_scipy(k, n):
    ci = scipy.stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    assert rt._cp(k, n) == pytest.approx((ci.low, ci.high), abs=1e-12)
    assert all(math.isnan(v) for v in rt._cp(0, 0))


def test_bootstrap_needs_enough_units_and_covers_the_statistic():
    rng = np.random.default_rng(0)
    assert all(math.isnan(v) for v in rt._boot(np.ones((rt.MIN_BOOT - 1, 1)), np.mean, 100,
                                               rng))
    x = rng.normal(size=(400, 1))
    lo, hi = rt._boot(x, lambda a: float(np.mean(a)), 2000, rng)
    se = float(np.std(x)) / math.sqrt(len(x))
    assert lo < float(np.mean(x)) < hi
    assert hi - lo == pytest.approx(2 * 1.96 * se, rel=0.15)  # the normal-theory width


@pytest.fixture(scope="module")
def section(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trk")
    old = dict(rt.SETTINGS)
    rt.SETTINGS["tiny-tracking"] = TINY
    try:
        sec = rt.tracking_section(SimpleNamespace(name="tiny-tracking"), folder / "tracking",
                                  folder / "figures")
    finally:
        rt.SETTINGS.clear()
        rt.SETTINGS.update(old)
    return folder, sec


def test_section_scores_are_consistent(section):
    folder, sec = section
    d = sec.data
    drives = d["drives"]
    assert [r["kind"] for r in drives] == ["drift-free", "onset"]
    tracked = [r for r in drives if r.get("error") is None]
    lp = d["lapses"]
    assert lp["tp"] == sum(r["lapses_found"] for r in tracked)
    assert lp["tp"] + lp["fn"] == sum(r["lapses_true"] for r in tracked)
    hours = sum(r["monitored_h"] for r in tracked if r["kind"] == "drift-free")
    fa = d["false_alarms"]
    assert [r["nominal_per_h"] for r in fa] == [0.1, 5.0]
    for r in fa:
        assert r["hours"] == pytest.approx(hours)
        lo, hi = r["ci"]
        assert lo <= r["rate_per_h"] <= hi
    rm = sec.tables["tracking_rmse"]
    assert set(rm["quantity"]) == {"Tp", "Th", "td", "Tp-td", "Th+td", "noise"}
    n_all = rm[(rm.quantity == "Tp") & (rm.windows == "all")].n.iloc[0]
    n_win = int(round((TINY.minutes * 60 - TINY.window) / TINY.step)) + 1
    assert n_all == -(-n_win // math.ceil(TINY.window / TINY.step))  # non-overlapping windows
    assert (rm.rmse.dropna() >= 0).all()
    md = "\n".join(sec.markdown)
    assert md.startswith("## Fatigue that sets in during a drive")
    assert "NaN" not in md and "nan" not in md
    assert (folder / "figures" / "tracking.png").is_file() and "tracking" in sec.figures
    text = (folder / "tracking" / "section.json").read_text()
    json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in section.json"))


def test_section_is_reused_and_custom_specs_skip_it(section, monkeypatch):
    folder, sec = section
    monkeypatch.setitem(rt.SETTINGS, "tiny-tracking", TINY)
    monkeypatch.setattr(rt, "run_tracking", lambda *a, **k: pytest.fail("recomputed"))
    again = rt.tracking_section(SimpleNamespace(name="tiny-tracking"), folder / "tracking",
                                folder / "figures2")
    assert again.markdown == sec.markdown
    assert (folder / "figures2" / "tracking.png").is_file()
    assert rt.tracking_section(SimpleNamespace(name="custom"), folder / "x", folder / "y") is None
    assert {"quick", "paper"} <= set(rt.SETTINGS)


def _without_seconds(d):
    from fatigue_sim._storage import json_bytes
    from fatigue_sim.reproduce.report import _clean

    return json_bytes(_clean({k: v for k, v in d.items() if k != "seconds"}))


def test_drives_on_two_workers_give_the_serial_section_bit_for_bit(tmp_path):
    """The drives run on worker processes (one numba thread each) and are gathered in drive
    order: the section's numbers are those of the serial run in this process, to the bit."""
    two = rt.run_tracking(TINY, tmp_path / "two.png", workers=2)
    one = rt.run_tracking(TINY, tmp_path / "one.png", executor="inline")
    assert _without_seconds(two) == _without_seconds(one)
    assert [r["drive"] for r in one["drives"]] == ["drift-free 0", "onset 0"]
    assert (tmp_path / "two.png").is_file() and (tmp_path / "one.png").is_file()


def test_one_drive_is_a_pure_function_of_its_task():
    """A drive's result does not depend on what ran before it in the process (a worker runs
    any subset of the drives, in any order)."""
    tasks = rt._drive_tasks(TINY)
    assert [t.index for t in tasks] == list(range(len(tasks)))
    last = rt.run_drive(tasks[-1])
    first = rt.run_drive(tasks[0])
    again = rt.run_drive(tasks[-1])
    for k in ("row", "errors", "errors_all", "ident", "lapses", "false_alarms"):
        assert last[k] == again[k], k
    assert first["false_alarms"] is not None and first["result"] is None  # drift-free
    assert last["false_alarms"] is None and last["result"] is not None  # onset
    assert list(first["false_alarms"]) == [TINY.false_alarm_rate, *TINY.retest_rates]


def test_bad_worker_count_is_refused():
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        rt.run_tracking(TINY, workers=0)
