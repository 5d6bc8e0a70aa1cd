"""The command line: outputs, one-line errors, no half-written files."""

import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from fatigue_sim import Road
from fatigue_sim.cli import main
from fatigue_sim.io import read_trajectory_table


def test_simulate_writes_parquet_and_png(tmp_path, capsys):
    out = tmp_path / "run.parquet"
    rc = main(["simulate", "--road", "paper", "--level", "moderate", "--duration", "20",
               "--seed", "3", "--out", str(out)])
    assert rc == 0
    assert out.is_file() and out.with_suffix(".png").is_file()
    table, meta = read_trajectory_table(out)
    assert table.num_rows == 2000 and meta["dt"] == 0.01
    assert meta["units"]["delta_sw"] == "rad"
    road = Road.from_dict(meta["episodes"][0]["road"])
    assert road == Road.preset("paper", seed=0)
    assert "RMS lateral offset" in capsys.readouterr().out
    assert pq.read_schema(out).field("y").metadata[b"unit"] == b"m"


def test_simulate_explicit_parameters_csv(tmp_path):
    road = Road.preset("large_curvature", seed=1)
    rj = tmp_path / "road.json"
    road.to_json(rj)
    out = tmp_path / "run.csv"
    rc = main(["simulate", "--road", str(rj), "--Tp", "1.3", "--Th", "0.12", "--td", "0.25",
               "--noise-deg", "0.5", "--duration", "10", "--out", str(out)])
    assert rc == 0
    table, meta = read_trajectory_table(out)
    assert meta["episodes"][0]["driver"]["Tp"] == 1.3
    assert np.all(np.isfinite(table.column("delta_sw").to_numpy()))


@pytest.mark.parametrize("args,match", [
    (["--Tp", "-1", "--Th", "0.1", "--td", "0.2"], "DriverParams.Tp"),
    (["--Tp", "1.2", "--Th", "0.1"], "give --level, or all of"),
    (["--level", "none", "--Tp", "1.2"], "not both"),
    (["--level", "none", "--duration", "400"], "road too short"),
    (["--level", "none", "--road", "nowhere.json"], "file not found"),
    (["--level", "none", "--dt", "0"], "dt"),
    (["--level", "none", "--vehicle", "tank"], "vehicle variant"),
])
def test_bad_input_is_one_line(tmp_path, capsys, args, match):
    out = tmp_path / "x.parquet"
    rc = main(["simulate", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and match in err and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_malformed_road_json_via_console_script(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"points": [[0, 0], [1, 0], [2, 0]]}')
    exe = os.path.join(os.path.dirname(sys.executable), "fatigue-sim")
    proc = subprocess.run([exe, "simulate", "--road", str(bad), "--level", "none", "--out",
                           str(tmp_path / "o.parquet")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "at least 4" in proc.stderr
    assert "Traceback" not in proc.stderr
    proc = subprocess.run([exe, "simulate", "--bogus"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0


def test_demo(tmp_path, capsys):
    assert main(["demo", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for level in ("none", "slight", "moderate"):
        assert level in out
    assert (tmp_path / "demo.png").is_file() and (tmp_path / "demo.parquet").is_file()


def test_trajectory_writers_round_trip(tmp_path):
    import math

    from fatigue_sim import DriverParams, VehicleParams, simulate

    road = Road.preset("gentle", seed=0)
    tr = simulate(road, VehicleParams(), [DriverParams(1.4, 0.1, 0.2, math.radians(0.5))] * 2,
                  duration=5.0, seed=[1, 2])
    for path in (tr.to_parquet(tmp_path / "a.parquet"), tr.to_csv(tmp_path / "a.csv")):
        table, meta = read_trajectory_table(path)
        assert table.num_rows == 1000 and len(meta["episodes"]) == 2
        y = table.column("y").to_numpy().reshape(2, 500)
        np.testing.assert_array_equal(y, tr.y)
    s = tr.summary()
    assert s["rms_y"].shape == (2,) and not s["diverged"].any()


def test_metrics_on_a_very_short_episode_are_finite():
    from fatigue_sim import DriverParams, VehicleParams, simulate

    tr = simulate(Road.preset("gentle", seed=0), VehicleParams(),
                  DriverParams(1.4, 0.1, 0.2, 0.01), duration=1.0, seed=0)
    for value in tr.summary().values():
        assert np.all(np.isfinite(value))
