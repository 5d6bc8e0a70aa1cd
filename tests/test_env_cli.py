"""The ``fatigue-sim rollout`` CLI plugin."""

from __future__ import annotations

from fatigue_sim.cli import main
from fatigue_sim.io import read_trajectory_table


def test_rollout_command_writes_episodes(tmp_path, capsys):
    out = tmp_path / "run.parquet"
    rc = main(["rollout", "--driver", "pid", "--episodes", "2", "--duration", "2",
               "--road-seed", "1", "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS lateral offset" in text and "left the road or diverged: 0" in text
    table, meta = read_trajectory_table(out)
    assert table.num_rows == 2 * 200 and meta["dt"] == 0.01


def test_rollout_command_reports_bad_input_in_one_line(capsys):
    assert main(["rollout", "--driver", "preview", "--td", "0.001", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fatigue-sim: error: DriverParams.td") and err.count("\n") == 1
    assert main(["rollout", "--driver", "sb3"]) == 2
