"""`roadmimic perf env` and `roadmimic scenarios preview` as a user runs them."""

from __future__ import annotations

import json

import imageio.v3 as iio
import pytest

from roadmimic.bench.cli import main


@pytest.mark.parametrize("name", ["ring", "highway"])
def test_perf_env_reports_wrapper_raw_and_ratio(name, capsys):
    assert main(["perf", "env", name, "--steps", "10", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("wrapper_agent_steps_per_s", "raw_agent_steps_per_s", "ratio"):
        assert result[key] > 0, key
    ratio = result["raw_agent_steps_per_s"] / result["wrapper_agent_steps_per_s"]
    assert result["ratio"] == pytest.approx(ratio)


@pytest.mark.parametrize("name", ["ring", "roundabout"])
def test_preview_writes_an_animated_gif(name, tmp_path, capsys):
    out = tmp_path / f"{name}.gif"
    assert main(["scenarios", "preview", name, "--out", str(out), "--steps", "3"]) == 0
    frames = iio.imread(out, index=None)
    assert frames.shape[0] == 4 and frames.shape[-1] in (3, 4)
    assert frames.std() > 0, "the frames are blank"
