"""Demonstrations out to Minari: one Minari episode per agent trajectory, holding exactly the
dataset's rows, readable by Minari itself."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from roadmimic.bench.cli import main
from roadmimic.data import datasets
from roadmimic.data.transitions import Transitions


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
    capsys.readouterr()
    assert main(["demos", "export", str(ring_demos), "--out", str(out)]) == 2
    assert "already exists; --force replaces it" in capsys.readouterr().err
    assert main(["demos", "export", str(ring_demos), "--out", str(out), "--force"]) == 0
    assert main(["demos", "export", str(ring_demos), "--out", str(ring_demos), "--force"]) == 2
    assert "an input of this command" in capsys.readouterr().err
    elsewhere = tmp_path / "notes"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("mine")
    assert main(["demos", "export", str(ring_demos), "--out", str(elsewhere), "--force"]) == 2
    assert "is not an export directory" in capsys.readouterr().err
    assert (elsewhere / "keep.txt").read_text() == "mine"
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


def _as_imitation_reads(out):
    """The rows of an imitation-format export, decoded as imitation 1.0's
    ``serialize.load`` does (``datasets.load_from_disk``, numpy columns, JSON infos)."""
    import datasets as hf

    table = hf.load_from_disk(str(out))
    assert set(table.features) == {"obs", "acts", "infos", "terminal", "rews"}
    assert table.features["obs"].feature.feature.dtype == "float32"  # stored as the dataset's
    return [{key: (np.asarray(value) if key != "infos" else [json.loads(i) for i in value])
             for key, value in row.items()} for row in table]


def test_imitation_export_holds_every_agent_trajectory(ring_demos, tmp_path, capsys):
    out = tmp_path / "imitation"
    assert main(["demos", "export", str(ring_demos), "--out", str(out),
                 "--format", "imitation"]) == 0
    assert "load_with_rewards" in capsys.readouterr().out
    demos = datasets.load(ring_demos)
    rows = Transitions.from_demonstrations(demos)
    trajectories = _as_imitation_reads(out)
    assert len(trajectories) == len(np.unique(rows.traj)) == 2 * 4
    assert sum(len(t["acts"]) for t in trajectories) == len(rows)
    for number, t in enumerate(trajectories):
        mine = np.flatnonzero(rows.traj == number)
        mine = mine[np.argsort(rows.step[mine])]
        assert t["acts"].dtype == np.int64
        np.testing.assert_array_equal(t["obs"][:-1], rows.obs[mine])  # T + 1 observations
        np.testing.assert_array_equal(t["obs"][-1], rows.next_obs[mine[-1]])
        np.testing.assert_array_equal(t["acts"], rows.actions[mine])
        np.testing.assert_array_equal(t["rews"], demos.rewards[mine])
        assert len(t["infos"]) == len(t["acts"]) and t["terminal"]
        assert t["infos"][-1] == {"terminated": bool(rows.done[mine[-1]]),
                                  "truncated": bool(demos.truncated[mine[-1]])}
        assert all(info == {} for info in t["infos"][:-1])
    marker = json.loads((out / "roadmimic-export.json").read_text())
    assert marker["kind"] == "roadmimic.imitation"
    # an export replaces an export (of either format) with --force, never a dataset
    assert main(["demos", "export", str(ring_demos), "--out", str(out)]) == 2
    assert main(["demos", "export", str(ring_demos), "--out", str(out), "--force"]) == 0
    assert not (out / "state.json").exists() and (out / "roadmimic-export.json").exists()
    assert main(["demos", "export", str(ring_demos), "--out", str(ring_demos.parent),
                 "--format", "imitation", "--force"]) == 2


PEER = Path(__file__).resolve().parents[1] / ".venv-imitation" / "bin" / "python"


@pytest.mark.skipif(not PEER.exists(), reason="no .venv-imitation (scripts/peer-imitation "
                                              "makes it)")
def test_imitation_itself_loads_the_export(ring_demos, tmp_path):
    out = tmp_path / "imitation"
    assert main(["demos", "export", str(ring_demos), "--out", str(out),
                 "--format", "imitation"]) == 0
    script = ("import sys; from imitation.data import serialize, rollout\n"
              "t = serialize.load_with_rewards(sys.argv[1])\n"
              "print(len(t), len(rollout.flatten_trajectories(list(t))))\n")
    done = subprocess.run([str(PEER), "-c", script, str(out)], capture_output=True, text=True,
                          timeout=300, check=True)
    assert done.stdout.split() == ["8", str(len(Transitions.from_demonstrations(
        datasets.load(ring_demos))))]
