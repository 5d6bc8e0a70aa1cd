"""``reproduce`` end to end on a tiny spec: outputs, reuse, resume after a kill, determinism
across worker counts, retried failures, and bad input (one line, exit 2)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fatigue_sim.campaign import QUICK
from fatigue_sim.reproduce.spec import (
    AnalysisSpec,
    ConvergenceSpec,
    Pipeline,
    ReproduceSpec,
)

pytestmark = pytest.mark.slow

TINY = ReproduceSpec(
    name="tiny",
    campaign=QUICK.replace(name="tiny", profiles=("average",), levels=("none", "moderate"),
                           vehicles=("default",), repetitions=3, duration=8.0,
                           episodes_per_part=4),
    pipelines=(Pipeline("rcqga", "paper", options=(("gen_max", 3),)),
               Pipeline("lsq", "ml", budget=300, intervals="wald")),
    convergence=ConvergenceSpec(methods=("rcqga", "qga", "ga", "lsq"), budget=360,
                                road_kinds=("large_curvature",), seeds=2),
    analysis=AnalysisSpec(n_boot=20, bayes_samples=10, cv_folds=2))

FIGURES = ("fig3", "fig4", "fig5", "fig6a", "fig6b")


def _results(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())["results"]


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("spec") / "tiny.toml"
    path.write_text(TINY.to_toml())
    return path


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    from fatigue_sim.reproduce import run

    out = tmp_path_factory.mktemp("repro") / "a"
    report = run(TINY, out, workers=1, progress=False)
    return out, report


def test_spec_file_round_trips(spec_file):
    assert ReproduceSpec.from_toml(spec_file).to_dict() == TINY.to_dict()


def test_end_to_end_outputs(clean_run):
    import matplotlib.image as mpimg

    out, report = clean_run
    for name in ("report.md", "report.json", "experiment.json"):
        assert (out / name).is_file()
    for f in FIGURES:
        png = out / "figures" / f"{f}.png"
        assert report.figures[f] == png and png.is_file()
        img = mpimg.imread(png)
        assert img.shape[0] > 300 and img.shape[1] > 500
        assert float(np.var(img[..., :3])) > 1e-3  # not blank
    for t in ("claims", "claim_tests", "parameters", "identification_error", "convergence",
              "track", "variance_split", "variance_growth", "classification", "timings"):
        assert (out / "tables" / f"{t}.csv").is_file()
        assert len(report.tables[t])
    ids = set(report.claims["id"])
    assert {"C1", "C1a", "C1b", "C2", "C3", "C4", "C5", "C5b", "C4-td", "C5a-Tp"} <= ids
    allowed = {"confirmed", "missed", "spurious", "absent", "not confirmed", "not testable"}
    for key in ("rcqga-paper", "lsq-ml"):
        assert set(report.verdicts[key].values()) <= allowed
    md = (out / "report.md").read_text()
    assert "## The paper's conclusions, tested" in md and "figures/fig6b.png" in md
    from fatigue_sim.machine import machine_line

    assert f"Machine: {machine_line()}" in md  # the timings say where they were measured
    rj = json.loads((out / "report.json").read_text())
    assert rj["environment"]["machine"] == machine_line()
    assert rj["environment"]["libraries"]["numpy"] == np.__version__
    assert f"numpy {np.__version__}" in md  # and the library versions
    assert report.n_failed == 0 and "C5b" in report.claims_table()
    # the variance split is an identity
    vs = report.tables["variance_split"]
    np.testing.assert_allclose(vs.var_identified, vs.var_true + vs.var_error + vs.two_cov,
                               rtol=1e-9, atol=1e-15)


def test_killed_run_resumes_to_the_same_numbers_with_other_workers(clean_run, tmp_path,
                                                                   spec_file):
    """A run with 2 worker processes, killed during identification, then resumed in this
    process, gives the numbers of the clean 1-process run."""
    out = tmp_path / "b"
    code = ("from fatigue_sim.reproduce import run; "
            f"run({str(spec_file)!r}, {str(out)!r}, workers=2, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = out / "identification" / "rcqga-paper.parquet.parts"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(parts.glob("task-*.parquet"))) >= 1:
                break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode != 0, "the run finished before it could be killed"
    assert not (out / "report.md").exists()
    from fatigue_sim.reproduce import run

    run(spec_file, out, workers=1, progress=False)
    assert _results(out) == _results(clean_run[0])


def test_failed_identifications_are_counted_and_retried(clean_run, tmp_path, monkeypatch):
    import fatigue_sim.identification.campaign_worker as ident  # where the worker looks it up
    from fatigue_sim.reproduce import run

    real = ident.identify

    def flaky(rec, *a, **kw):
        if rec.episode_id == 1 and kw.get("method") == "rcqga":
            raise RuntimeError("injected failure")
        return real(rec, *a, **kw)

    out = tmp_path / "c"
    monkeypatch.setattr(ident, "identify", flaky)
    rep = run(TINY, out, workers=1, progress=False)
    assert rep.n_failed == 1 and rep.failures["rcqga-paper"]["episodes"] == [1]
    assert "injected failure" in (out / "report.md").read_text()
    monkeypatch.setattr(ident, "identify", real)
    rep = run(TINY, out, workers=1, progress=False)  # retried: now it succeeds
    assert rep.n_failed == 0
    assert _results(out) == _results(clean_run[0]) == rep.results
    st = json.loads((out / "report.json").read_text())["stages"]  # the rest was reused
    assert st["generate"]["generated_parts"] == 0
    assert st["identify"]["lsq-ml"]["tasks_run"] == 0
    assert st["identify"]["rcqga-paper"]["tasks_run"] == 1
    assert st["identify"]["rcqga-paper"]["retried_this_run"] == 1
    assert st["convergence"]["runs_reused"] == st["convergence"]["runs"]


# --------------------------------------------------------------------------------------------
# bad input: one line, exit 2
# --------------------------------------------------------------------------------------------
def _cli(args, capsys):
    from fatigue_sim.cli import main

    rc = main(["reproduce", "--quiet", "--workers", "1", *args])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


def test_unknown_scale_and_malformed_spec(tmp_path, capsys):
    rc, err = _cli(["--scale", "huge", "--out", str(tmp_path / "x")], capsys)
    assert rc == 2 and len(err) == 1 and "--scale must be one of quick, paper" in err[0]
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\ncampaign = "quick"\n[[pipelines]]\nmethod = "rcqga"\n'
                   'budgett = 3\n')
    rc, err = _cli(["--scale", str(bad), "--out", str(tmp_path / "y")], capsys)
    assert rc == 2 and len(err) == 1 and "unknown key(s) ['budgett']" in err[0]
    bad.write_text("name = [")
    rc, err = _cli(["--scale", str(bad)], capsys)
    assert rc == 2 and "not valid TOML" in err[0]
    rc, err = _cli(["--scale", "quick", "--methods", "rcqga,nosuch"], capsys)
    assert rc == 2 and "nosuch" in err[0]
    rc, err = _cli(["--scale", "quick", "--vehicle-model", "nosuch"], capsys)
    assert rc == 2 and len(err) == 1 and "vehicle-model" in err[0]
    assert "'linear'" in err[0] and "'complex'" in err[0]
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_directory_of_another_experiment_is_refused(clean_run, spec_file, tmp_path, capsys):
    out = clean_run[0]
    other = tmp_path / "other.toml"
    other.write_text(TINY.replace(identification_seed=1).to_toml())
    before = (out / "report.md").read_text()
    rc, err = _cli(["--scale", str(other), "--out", str(out)], capsys)
    assert rc == 2 and len(err) == 1 and "holds a different experiment" in err[0]
    assert "identification_seed" in err[0]
    assert (out / "report.md").read_text() == before
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    rc, err = _cli(["--scale", str(spec_file), "--out", str(foreign)], capsys)
    assert rc == 2 and "holds no reproduction" in err[0]
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


def test_dataset_failing_its_checksums_stops_the_run(clean_run, spec_file, tmp_path, capsys):
    out = tmp_path / "d"
    shutil.copytree(clean_run[0], out)
    part = sorted((out / "dataset" / "steps").glob("part-*.parquet"))[0]
    data = bytearray(part.read_bytes())
    data[len(data) // 2] ^= 0xFF
    part.write_bytes(bytes(data))
    (out / "report.md").unlink()
    (out / "report.json").unlink()
    rc, err = _cli(["--scale", str(spec_file), "--out", str(out)], capsys)
    assert rc == 2 and len(err) == 1 and "integrity" in err[0] and "--repair" in err[0]
    assert not (out / "report.md").exists() and not (out / "report.json").exists()
    rc, _ = _cli(["--scale", str(spec_file), "--out", str(out), "--repair"], capsys)
    assert rc == 0
    assert _results(out) == _results(clean_run[0])


def test_warm_up_runs_every_part_once_and_tracking_only_for_the_built_in_scales(tmp_path,
                                                                                monkeypatch):
    from fatigue_sim.reproduce import stages
    from fatigue_sim.reproduce.spec import builtin_spec

    ran = []
    monkeypatch.setattr(stages, "run_warm_up_part", lambda t: ran.append(t.part) or 0.0)
    for spec, parts in ((TINY, ["generate", "identify"]),
                        (builtin_spec("quick"), ["generate", "tracking", "identify"])):
        ran.clear()
        scratch = tmp_path / spec.name / ".warmup"
        scratch.mkdir(parents=True)
        stages.warm_up(spec, spec.effective_campaign(), scratch, workers=1)
        assert ran == parts
        assert not scratch.exists()
    with pytest.raises(ValueError, match="warm-up part must be one of generate, tracking"):
        monkeypatch.undo()
        stages.run_warm_up_part(stages.WarmUpTask("compile", TINY, TINY.campaign,
                                                  str(tmp_path / "x")))


def test_track_differences_rows_follow_each_source_in_its_frame_order(clean_run):
    """The replays load each block of episodes once for every source; the rows are still one
    source after another in each frame's order, and equal the one-episode replays against
    the recorded track read with Dataset.steps, to the bit."""
    import pandas as pd

    from fatigue_sim.dataset import load
    from fatigue_sim.reproduce.replay import WARMUP, replay, track_differences

    out, _ = clean_run
    ds = load(out / "dataset")
    eps = ds.episodes.to_pandas()
    truth = eps[["episode_id", "Tp", "Th", "td"]]
    other = truth.iloc[[5, 0, 2, 5]].assign(Tp=lambda f: f.Tp * 1.1)  # unsorted, repeated
    res = track_differences(ds, {"truth": truth.iloc[::-1], "other": other})
    assert list(zip(res.source, res.episode_id)) == (
        [("truth", int(e)) for e in truth.episode_id[::-1]]
        + [("other", int(e)) for e in other.episode_id])
    k0 = int(round(WARMUP / ds.spec.dt))
    for (src, frame) in (("truth", truth.iloc[::-1]), ("other", other)):
        got = res[res.source == src]
        for j, (e, tp, th, td) in enumerate(frame.itertuples(index=False)):
            tr = replay(ds, np.array([e]), np.array([[tp, th, td]]))
            y = ds.steps([int(e)], columns=["y"]).column("y").to_numpy()
            d = np.asarray(tr.y).reshape(-1)[k0:] - y[k0:]
            assert got.rms_diff.iloc[j] == float(np.sqrt(np.mean(d**2)))
            assert got.max_diff.iloc[j] == float(np.max(np.abs(d)))
    assert isinstance(res, pd.DataFrame) and not res.isna().any().any()
