"""Demonstrations out to Minari: one Minari episode per agent trajectory, holding exactly the
dataset's rows, readable by Minari itself (issue 15, datasets in and out)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from roadmimic.agents.data import datasets
from roadmimic.agents.data.transitions import Transitions
from roadmimic.bench.cli import main


@pytest.fixture(scope="module")
def ring_demos(tmp_path_factory, scenario_copy):
    root = tmp_path_factory.mktemp("export")
    out = root / "demos"
    datasets.generate(scenario_copy(root, "ring", 10), split="train", episodes=2, seed=5, out=out)
    return out


def test_minari_export_round_trips_every_agent_trajectory(ring_demos, tmp_path, capsys,
                                                          monkeypatch):
    out = tmp_path / "minari"
    assert main(["demos", "export", str(ring_demos), "--out", str(out)]) == 0
    assert "roadmimic/ring-train-expert-v0" in capsys.readouterr().out
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(out))
    import minari

    exported = minari.load_dataset("roadmimic/ring-train-expert-v0")
    demos = datasets.load(ring_demos)
    rows = Transitions.from_demonstrations(demos)
    assert exported.total_episodes == len(np.unique(rows.traj)) == 2 * 4  # 4 agents per episode
    assert exported.total_steps == len(rows)
    assert exported.action_space == datasets.space_from_json(
        demos.metadata["spaces"]["action"], "action")
    for ep in exported.iterate_episodes():
        mine = np.flatnonzero(rows.traj == ep.id)
        mine = mine[np.argsort(rows.step[mine])]
        np.testing.assert_array_equal(ep.observations[:-1], rows.obs[mine])
        np.testing.assert_array_equal(ep.observations[-1], rows.next_obs[mine[-1]])
        np.testing.assert_array_equal(ep.actions, rows.actions[mine])
        np.testing.assert_array_equal(ep.rewards, demos.rewards[mine])
        assert ep.terminations[-1] or ep.truncations[-1]
    marker = json.loads((out / "roadmimic-export.json").read_text())
    assert marker["source"]["scenario"]["hash"] == demos.metadata["scenario"]["hash"]
    # replaced only with --force, and only an export; nothing written outside --out
    assert main(["demos", "export", str(ring_demos), "--out", str(out)]) == 2
    assert main(["demos", "export", str(ring_demos), "--out", str(out), "--force"]) == 0
    assert main(["demos", "export", str(ring_demos), "--out", str(ring_demos), "--force"]) == 2
    assert not os.path.exists(os.path.expanduser("~/.minari"))


def test_export_checks_the_dataset_first(ring_demos, tmp_path, capsys):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(ring_demos, broken)
    (broken / datasets.DATA_FILE).write_bytes(b"not parquet")
    assert main(["demos", "export", str(broken), "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "transitions.parquet" in err[0]
    assert not (tmp_path / "m").exists()
