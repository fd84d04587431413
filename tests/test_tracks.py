"""Tracks in and out in highD's layout: every vehicle of our own
expert rollouts written as highD recordings and read back gives the dataset's observations and,
inferred from the kinematics, its actions; a malformed track file is one line naming the column."""

from __future__ import annotations

import csv
import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from roadmimic.bench.cli import main
from roadmimic.data import datasets


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory, scenario_copy):
    root = tmp_path_factory.mktemp("tracks")
    scenario = scenario_copy(root, "highway", 40)
    datasets.generate(scenario, split="train", episodes=2, seed=3, out=root / "demos")
    assert main(["demos", "export", str(root / "demos"), "--format", "highd",
                 "--out", str(root / "highd")]) == 0
    tracks = sorted((root / "highd").glob("*_tracks.csv"))
    assert [t.name for t in tracks] == ["01_tracks.csv", "02_tracks.csv"]
    assert main(["demos", "import", *map(str, tracks), "--scenario", str(scenario),
                 "--out", str(root / "imported")]) == 0
    return root, scenario, tracks


def _rows(path):
    table = pq.read_table(path / datasets.DATA_FILE,
                          columns=["episode", "step", "vehicle_id", "obs", "action"])
    return {(e, s, v): (np.asarray(o), np.asarray(a)) for e, s, v, o, a in zip(
        *(table.column(c).to_pylist() for c in table.column_names))}


def test_expert_rollouts_round_trip_through_highd_tracks(round_trip, capsys):
    root, _, tracks = round_trip
    with tracks[0].open() as fh:
        header = next(csv.reader(fh))
    assert header[:4] == ["frame", "id", "x", "y"] and "laneId" in header
    ids = json.loads((root / "highd" / "roadmimic-export.json").read_text())["ids"]
    original, imported = _rows(root / "demos"), _rows(root / "imported")
    meta = datasets.check(root / "imported")
    # every vehicle is a demonstrator, background traffic too
    assert meta["policy"] == "tracks" and meta["counts"]["agents"] == sum(map(len, ids))
    assert meta["counts"]["agents"] > datasets.read_metadata(root / "demos")["counts"]["agents"]
    pairs = [(value, imported[(e, s, str(ids[e][v]))]) for (e, s, v), value in original.items()]
    assert len(pairs) == len(original)  # each agent's every step is there
    obs_error = max(np.abs(a[0] - b[0]).max() for a, b in pairs)
    assert obs_error < 1e-6  # the scenario's own observation, rebuilt from the tracks
    accel = np.mean([a[1][0] == b[1][0] for a, b in pairs])
    lane = np.mean([a[1][1] == b[1][1] for a, b in pairs])
    changes = [(a[1][1], b[1][1]) for a, b in pairs if a[1][1] != 1]
    assert accel == 1.0  # a held acceleration is exactly Δv / Δt
    assert len(changes) >= 10 and lane >= 0.99
    assert np.mean([x == y for x, y in changes]) >= 0.8  # the step a lane change is asked at


def test_imported_tracks_train_and_refuse_a_replay(round_trip, tmp_path, capsys):
    root, scenario, _ = round_trip
    assert main(["train", "bc", str(scenario), "--demos", str(root / "imported"),
                 "--out", str(tmp_path / "bc"), "--seed", "0", "--set", "epochs=2"]) == 0
    capsys.readouterr()
    assert main(["demos", "check", str(root / "imported"), "--relabel", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "policy" in err[0] and "seeds" in err[0]
    # an imported dataset cannot be re-simulated into tracks either
    assert main(["demos", "export", str(root / "imported"), "--format", "highd",
                 "--out", str(tmp_path / "again")]) == 2


def _mangled(root, tmp_path, edit_tracks=None, edit_meta=None):
    """A copy of recording 01 with its text edited."""
    out = tmp_path / "mangled"
    out.mkdir(exist_ok=True)
    for name, edit in (("01_tracks.csv", edit_tracks), ("01_recordingMeta.csv", edit_meta)):
        text = (root / "highd" / name).read_text()
        (out / name).write_text(edit(text) if edit else text)
    return out / "01_tracks.csv"


def _second_row(column, value):
    def edit(text):
        lines = text.splitlines()
        header = lines[0].split(",")
        cells = lines[1].split(",")
        cells[header.index(column)] = value
        lines[1] = ",".join(cells)
        return "\n".join(lines) + "\n"
    return edit


@pytest.mark.parametrize("edit_tracks, edit_meta, field", [
    (lambda t: t.replace("laneId", "lane", 1), None, "laneId"),
    (_second_row("x", "nan"), None, "x"),
    (_second_row("xVelocity", "abc"), None, "xVelocity"),
    (_second_row("width", "0"), None, "width"),
    (_second_row("frame", "1.5"), None, "frame"),
    (lambda t: "\n".join(t.splitlines()[:2] + t.splitlines()[3:]) + "\n", None, "frame"),
    (None, lambda t: t.replace("-2.00;2.00", "2.00;-2.00"), "lowerLaneMarkings"),
    (None, lambda t: t.replace(",2.0,", ",0,"), "frameRate"),
    (None, lambda t: t.replace("frameRate", "fps"), "frameRate"),
])
def test_a_malformed_track_file_is_one_line_naming_the_column(round_trip, tmp_path, capsys,
                                                              edit_tracks, edit_meta, field):
    root, scenario, _ = round_trip
    bad = _mangled(root, tmp_path, edit_tracks, edit_meta)
    capsys.readouterr()
    assert main(["demos", "import", str(bad), "--scenario", str(scenario),
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err
    assert not (tmp_path / "out").exists()


def test_vehicles_of_the_upper_carriageway_are_left_out_and_counted(round_trip, tmp_path,
                                                                    capsys):
    root, scenario, _ = round_trip
    bad = _mangled(root, tmp_path, _second_row("xVelocity", "-20.0"))  # vehicle 1 drives in -x
    assert main(["demos", "import", str(bad), "--scenario", str(scenario),
                 "--out", str(tmp_path / "out"), "--json"]) == 0
    done = json.loads(capsys.readouterr().out)
    ids = json.loads((root / "highd" / "roadmimic-export.json").read_text())["ids"][0]
    assert done["upper_carriageway_left_out"] == 1 and done["agents"] == len(ids) - 1
    table = pq.read_table(tmp_path / "out" / datasets.DATA_FILE, columns=["vehicle_id"])
    assert "1" not in set(table.column(0).to_pylist())


def test_import_refuses_what_it_cannot_read(round_trip, tmp_path, capsys):
    root, scenario, tracks = round_trip
    lonely = tmp_path / "07_tracks.csv"
    shutil.copy(tracks[0], lonely)
    cases = [
        ([str(lonely), "--scenario", str(scenario)], "no NN_recordingMeta.csv beside it"),
        ([str(tracks[0]), "--scenario", "ring"], "needs a straight highway-env road"),
        ([str(tracks[0]), "--scenario", str(scenario), "--split", "nope"], "no split 'nope'"),
    ]
    for args, needle in cases:
        capsys.readouterr()
        assert main(["demos", "import", *args, "--out", str(tmp_path / "out")]) == 2, args
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, lines)
    # an output is never one of the command's inputs, nor a directory that is not a dataset
    assert main(["demos", "import", str(tracks[0]), "--scenario", str(scenario),
                 "--out", str(root / "highd"), "--force"]) == 2
    assert "an input of this command" in capsys.readouterr().err
    elsewhere = tmp_path / "notes"
    elsewhere.mkdir()
    (elsewhere / "keep.txt").write_text("mine")
    assert main(["demos", "import", str(tracks[0]), "--scenario", str(scenario),
                 "--out", str(elsewhere), "--force"]) == 2
    assert "is not a dataset directory" in capsys.readouterr().err
    assert (elsewhere / "keep.txt").read_text() == "mine"
    assert (root / "highd" / "01_tracks.csv").exists()


def test_tracks_at_highds_frame_rate_are_sampled_every_policy_step(round_trip, tmp_path):
    """25 Hz against a 0.5 s policy step: 12.5 frames a step, so tracks are interpolated."""
    _, scenario, _ = round_trip
    rows = [[f, vid, x0 + 20.0 * f / 25 + (1.0 * (f / 25) ** 2 / 2 if vid == 1 else 0.0), y,
             5.0, 2.0, 20.0 + (f / 25 if vid == 1 else 0.0), 0.0, 0.0, 0.0, 2]
            for vid, x0, y in ((1, 100.0, 7.0), (2, 140.0, 3.0)) for f in range(101)]
    with (tmp_path / "03_tracks.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows([["frame", "id", "x", "y", "width", "height", "xVelocity",
                                   "yVelocity", "xAcceleration", "yAcceleration", "laneId"],
                                  *rows])
    (tmp_path / "03_recordingMeta.csv").write_text(
        "id,frameRate,lowerLaneMarkings\n3,25,-2.00;2.00;6.00;10.00;14.00\n")
    assert main(["demos", "import", str(tmp_path / "03_tracks.csv"), "--scenario",
                 str(scenario), "--out", str(tmp_path / "out")]) == 0
    demos = datasets.load(tmp_path / "out")
    assert len(demos.step) == 2 * 8  # 4 s of track: 9 states, 8 steps each
    codec_bins = np.linspace(-6, 3, 10)
    accel = codec_bins[demos.actions[:, 0]]
    lanes = demos.actions[:, 1]
    assert set(accel[demos.agent == "vehicle_1"]) == {codec_bins[np.abs(codec_bins - 1).argmin()]}
    assert set(accel[demos.agent == "vehicle_2"]) == {codec_bins[np.abs(codec_bins).argmin()]}
    assert set(lanes) == {1}  # nobody changes lane
