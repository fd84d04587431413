"""Expert datasets: round trip, byte-identical regeneration, corruption detection, atomic writes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.data import datasets


@pytest.fixture(scope="module")
def ring_demos(tmp_path_factory, scenario_copy):
    root = tmp_path_factory.mktemp("ring")
    scenario = scenario_copy(root, "ring", 10)
    out = root / "demos"
    datasets.generate(scenario, split="train", episodes=3, seed=7, out=out)
    return scenario, out


def test_round_trip_loads_what_was_written(ring_demos):
    _, out = ring_demos
    demos = datasets.load(out)
    meta = demos.metadata
    assert meta["counts"]["episodes"] == 3 and len(demos) == meta["counts"]["transitions"] > 0
    assert demos.obs.shape == demos.next_obs.shape == (len(demos),
                                                       meta["spaces"]["observation"]["shape"][0])
    assert demos.actions.shape == (len(demos), 2) and demos.actions.dtype == np.int64
    nvec = np.array(meta["spaces"]["action"]["nvec"])
    assert ((demos.actions >= 0) & (demos.actions < nvec)).all()
    assert set(np.unique(demos.episode)) == {0, 1, 2}
    assert set(demos.records) >= {"x", "y", "speed", "lane_index", "collided"}
    assert meta["scenario"]["name"] == "ring" and meta["split"] == "train"
    assert len(meta["episode_seeds"]) == 3 and meta["counts"]["expert_queries"] == len(demos)
    assert {"highway-env", "libsumo", "pettingzoo"} <= set(meta["packages"])
    tensors = demos.as_tensors()
    assert tensors["obs"].shape[0] == len(demos)
    one = datasets.load(out, episodes=[1])
    assert set(one.episode) == {1} and len(one) < len(demos)
    with pytest.raises(datasets.DatasetError, match="no episode 9"):
        datasets.load(out, episodes=[9])
    with pytest.raises(datasets.DatasetError, match="holds split 'train'"):
        datasets.load(out, split="crowded")


def test_same_seed_gives_byte_identical_parquet(ring_demos, tmp_path):
    scenario, out = ring_demos
    again = tmp_path / "again"
    datasets.generate(scenario, split="train", episodes=3, seed=7, out=again)
    assert (again / datasets.DATA_FILE).read_bytes() == (out / datasets.DATA_FILE).read_bytes()
    other = tmp_path / "other"
    datasets.generate(scenario, split="train", episodes=3, seed=8, out=other)
    assert (other / datasets.DATA_FILE).read_bytes() != (out / datasets.DATA_FILE).read_bytes()


def test_relabelling_reproduces_stored_actions(ring_demos):
    _, out = ring_demos
    result = datasets.relabel(out)
    assert result["states"] == datasets.load(out).metadata["counts"]["transitions"]
    assert result["exact"] >= 0.99, result


def _copy(out, tmp_path):
    target = tmp_path / "copy"
    shutil.copytree(out, target)
    return target


def test_flipped_byte_is_detected_and_named(ring_demos, tmp_path, capsys):
    target = _copy(ring_demos[1], tmp_path)
    data = target / datasets.DATA_FILE
    raw = bytearray(data.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    data.write_bytes(bytes(raw))
    with pytest.raises(datasets.DatasetError, match="sha256 does not match"):
        datasets.check(target)
    assert main(["demos", "check", str(target)]) == 2
    err = capsys.readouterr().err
    assert "transitions.parquet" in err and "Traceback" not in err


def test_truncated_file_is_detected(ring_demos, tmp_path):
    target = _copy(ring_demos[1], tmp_path)
    data = target / datasets.DATA_FILE
    data.write_bytes(data.read_bytes()[:100])
    with pytest.raises(datasets.DatasetError, match=r"transitions\.parquet: .*truncated"):
        datasets.check(target)


def test_bad_metadata_is_refused(ring_demos, tmp_path):
    target = _copy(ring_demos[1], tmp_path)
    meta_file = target / datasets.META_FILE
    meta = json.loads(meta_file.read_text())
    meta_file.write_text("{not json")
    with pytest.raises(datasets.DatasetError, match="metadata.json: not valid JSON"):
        datasets.check(target)
    meta_file.write_text(json.dumps({**meta, "counts": "many"}))
    with pytest.raises(datasets.DatasetError, match="metadata.json: counts: expected a mapping"):
        datasets.check(target)
    meta["counts"]["transitions"] += 1
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(datasets.DatasetError, match="rows, metadata says"):
        datasets.check(target)
    meta_file.unlink()
    with pytest.raises(datasets.DatasetError, match="metadata.json: missing"):
        datasets.check(target)


def test_a_dataset_carries_its_scenario_to_any_directory(tmp_path, monkeypatch, capsys):
    # a user's own scenario, generated from its directory by a relative path
    made = tmp_path / "project"
    made.mkdir()
    text = (envs.scenario.SCENARIO_DIR / "ring.yaml").read_text()
    (made / "my_ring.yaml").write_text(text.replace("name: ring", "name: my_ring")
                                       .replace("horizon: 60", "horizon: 10"))
    monkeypatch.chdir(made)
    assert main(["demos", "generate", "my_ring.yaml", "--episodes", "1", "--seed", "0",
                 "--out", "demos"]) == 0
    meta = json.loads((made / "demos" / datasets.META_FILE).read_text())
    assert meta["scenario"]["yaml"] == (made / "my_ring.yaml").read_text()
    # checked and trained on from elsewhere, the scenario file gone: the dataset's own copy
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.move(made / "my_ring.yaml", elsewhere / "my_ring.yaml")
    monkeypatch.chdir(elsewhere)
    assert main(["demos", "check", str(made / "demos"), "--relabel", "1"]) == 0
    assert main(["train", "bc", "my_ring.yaml", "--demos", str(made / "demos"), "--out", "bc",
                 "--seed", "0", "--set", "epochs=1"]) == 0
    capsys.readouterr()


def test_a_changed_scenario_is_refused_for_training_and_a_forged_copy_on_check(
        ring_demos, tmp_path, capsys):
    scenario, out = ring_demos
    changed = tmp_path / "ring.yaml"
    changed.write_text(scenario.read_text().replace("vehicles: 18", "vehicles: 17"))
    assert main(["train", "bc", str(changed), "--demos", str(out), "--out",
                 str(tmp_path / "bc"), "--seed", "0"]) == 2
    assert "made from scenario ring" in capsys.readouterr().err
    target = _copy(out, tmp_path)
    meta_file = target / datasets.META_FILE
    meta = json.loads(meta_file.read_text())
    meta["scenario"]["yaml"] = changed.read_text()  # the copy no longer hashes as recorded
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(datasets.DatasetError, match="now hashes to"):
        datasets.check(target)
    for hostile in ("name: [unclosed", "!!python/object/apply:os.system ['touch pwned']",
                    "a: &x [1]\nb: [*x, *x]\n" * 2):
        meta["scenario"]["yaml"] = hostile  # read by the strict reader, never as code
        meta_file.write_text(json.dumps(meta))
        with pytest.raises(datasets.DatasetError, match="its scenario no longer loads"):
            datasets.check(target)
    assert not (tmp_path / "pwned").exists()


def test_interrupted_generation_leaves_nothing_and_keeps_old_data(ring_demos, tmp_path):
    scenario, out = ring_demos
    target = _copy(out, tmp_path)
    before = (target / datasets.DATA_FILE).read_bytes()

    def interrupt(episodes):
        for i in episodes:
            if i == 1:
                raise KeyboardInterrupt
            yield i

    with pytest.raises(KeyboardInterrupt):
        datasets.generate(scenario, split="train", episodes=3, seed=1, out=target, force=True,
                          progress=interrupt)
    assert (target / datasets.DATA_FILE).read_bytes() == before
    datasets.check(target)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    fresh = tmp_path / "fresh"
    with pytest.raises(KeyboardInterrupt):
        datasets.generate(scenario, split="train", episodes=3, seed=1, out=fresh,
                          progress=interrupt)
    assert not fresh.exists()


def test_cli_generate_refuses_to_overwrite(ring_demos, capsys):
    scenario, out = ring_demos
    before = (out / datasets.DATA_FILE).read_bytes()
    argv = ["demos", "generate", str(scenario), "--episodes", "1", "--seed", "0", "--out", str(out)]
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / datasets.DATA_FILE).read_bytes() == before


def test_force_never_replaces_something_that_is_not_a_dataset(tmp_path, capsys):
    precious = tmp_path / "notes"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    argv = ["demos", "generate", "ring", "--episodes", "1", "--seed", "0", "--out", str(precious),
            "--force"]
    assert main(argv) == 2
    assert "is not a dataset" in capsys.readouterr().err
    assert (precious / "thesis.tex").read_text() == "years of work"


def test_cli_generate_into_an_unwritable_place_exits_2(capsys):
    argv = ["demos", "generate", "ring", "--episodes", "1", "--seed", "0",
            "--out", "/proc/no-such-dir/demos"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "cannot write there" in err and "Traceback" not in err


def test_cli_generate_and_check(short_scenario, tmp_path, capsys):
    scenario = short_scenario("ring", 5)
    out = tmp_path / "d"
    assert main(["demos", "generate", str(scenario), "--episodes", "2", "--seed", "3",
                 "--out", str(out)]) == 0
    assert "2 episodes" in capsys.readouterr().out
    assert main(["demos", "check", str(out), "--relabel", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report[0]["ok"] and report[0]["relabel"]["exact"] >= 0.99
