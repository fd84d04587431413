"""The ``accel_steer`` expert keeps its lane at every policy step the schema allows, and
``roadmimic demos generate`` refuses an expert that crashes or leaves the road."""

from __future__ import annotations

import json

import pytest

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.data import datasets
from roadmimic.envs.actions import STEER_TOLERANCE
from roadmimic.envs.scenario import MAX_STEER_HOLD, ScenarioError

THREE_LANES = """\
name: {name}
backend: highway
road: {{type: highway, lanes: 3, speed_limit: 30}}
traffic:
  vehicles: 20
  drivers:
    - {{name: normal, share: 1.0, params: {{target_speed: 25}}}}
controlled: {{count: 6}}
action: {{mode: accel_steer, accel_range: [-6, 3], steer_max: 0.3}}
timing: {{sim_step: 0.1, policy_step: {policy_step}, horizon: {horizon}}}
splits:
  train: {{}}
  dense: {{traffic: {{vehicles: 30}}}}
"""


def _ends(scenario, episodes: int) -> tuple[int, dict[str, int]]:
    env = envs.make(scenario)
    expert = envs.expert_for(env)
    agents, ends = 0, {}
    for seed in range(episodes):
        env.reset(seed=seed)
        seen = set(env.agents)
        while env.agents:
            _, _, terms, _, infos = env.step(expert.label())
            for a, done in terms.items():
                if done:
                    ends[infos[a]["end"]] = ends.get(infos[a]["end"], 0) + 1
            seen |= set(env.agents)
        agents += len(seen)
    env.close()
    return agents, ends


@pytest.mark.parametrize("policy_step", [0.2, 0.3, MAX_STEER_HOLD])
def test_steering_expert_stays_on_a_three_lane_road_at_every_allowed_step(tmp_path,
                                                                          policy_step):
    # the road: with highway-env's per-frame steering controller held for 0.5 s, 13 of
    # 24 agents weaved off the road (heading oscillating by +-0.5 rad)
    file = tmp_path / "three.yaml"
    file.write_text(THREE_LANES.format(name="three", policy_step=policy_step, horizon=30))
    agents, ends = _ends(file, episodes=2)
    assert ends.get("off_road", 0) == 0 and ends.get("collision", 0) == 0, (agents, ends)


def test_steering_expert_merges_at_the_longest_allowed_step():
    agents, ends = _ends(envs.load_scenario("merge", timing={"policy_step": MAX_STEER_HOLD}),
                         episodes=3)
    assert ends.get("off_road", 0) == 0 and ends.get("collision", 0) == 0, (agents, ends)


def test_a_standing_expert_steers_as_its_observation_says():
    """On merge, cars wait at the end of the ramp. Standing centred and aligned in its lane, and
    keeping it, the expert steers straight: highway-env's speed floor of 1e-2 m/s had turned the heading error
    its last move left (1e-6 rad) into full lock, left or right, on 80% of those states, where a
    learner missed it."""
    env = envs.make(envs.load_scenario("merge"), seed=0)
    names = env.observer.feature_names()
    speed, offset, heading = (names.index(n) for n in ("speed", "lane_offset", "heading"))
    expert = envs.expert_for(env)
    standing = 0
    try:
        for seed in (0, 1, 2):
            obs, _ = env.reset(seed=seed)
            while env.agents:
                actions = expert.label()
                rules = expert.rules(list(obs))
                for agent, o in obs.items():
                    if rules[agent][1] == "lane_keeping" and o[speed] < 0.01 \
                            and abs(o[offset]) < 0.01 and abs(o[heading]) < 1e-3:
                        standing += 1
                        assert abs(expert.last_commands[agent][1]) < STEER_TOLERANCE, agent
                obs, *_ = env.step(actions)
    finally:
        env.close()
    assert standing > 50


def test_schema_refuses_a_steering_hold_longer_than_the_expert_keeps_lanes_with(tmp_path):
    file = tmp_path / "three.yaml"
    file.write_text(THREE_LANES.format(name="three", policy_step=1.0, horizon=30))
    with pytest.raises(ScenarioError) as err:
        envs.load_scenario(file)
    assert "timing.policy_step" in str(err.value) and "at most 0.5 s" in str(err.value)


def test_generate_reports_collision_and_off_road_rates(tmp_path, capsys):
    file = tmp_path / "three.yaml"
    file.write_text(THREE_LANES.format(name="three", policy_step=0.5, horizon=10))
    out = tmp_path / "d"
    assert main(["demos", "generate", str(file), "--episodes", "1", "--seed", "0",
                 "--out", str(out)]) == 0
    line = capsys.readouterr().out
    assert "collision rate 0.000" in line and "off-road rate 0.000" in line
    summary = json.loads((out / "metadata.json").read_text())["summary"]
    assert summary["off_road_rate"] == 0.0 and summary["collision_rate"] == 0.0


def _wide_roundabout(tmp_path):
    # the roundabout's curves need more steering than 0.3 rad: the expert runs wide
    text = (envs.scenario.SCENARIO_DIR / "roundabout.yaml").read_text()
    file = tmp_path / "roundabout.yaml"
    file.write_text(text.replace("mode: accel_lane", "mode: accel_steer\n  steer_max: 0.3")
                    .replace("policy_step: 0.5", "policy_step: 0.1"))
    return file


def test_generate_refuses_an_expert_that_leaves_the_road(tmp_path, capsys):
    file = _wide_roundabout(tmp_path)
    out = tmp_path / "d"
    assert main(["demos", "generate", str(file), "--episodes", "2", "--seed", "0",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert f"{file}: action.steer_max: the expert crashed with" in err[0]
    assert "more than the 10% allowed" in err[0]
    assert not out.exists()


def test_the_grid_refuses_an_expert_that_leaves_the_road_too(tmp_path):
    """The grid makes its demonstrations under the same limit as ``demos generate``."""
    from roadmimic.bench.grid import run
    from roadmimic.data.datasets import DatasetError

    file = _wide_roundabout(tmp_path)
    with pytest.raises(DatasetError, match=r"action\.steer_max: the expert crashed with"):
        run.make_demos({"scenario": str(file), "episodes": 2, "seed": 0,
                      "out": str(tmp_path / "demos")})
    assert not (tmp_path / "demos").exists()


def test_a_submissions_conformance_demos_refuse_a_failing_expert_too(tmp_path):
    """``submit``'s two-episode conformance demonstrations are made under the same limit."""
    import dataclasses

    from roadmimic.bench.grid import submissions

    file = _wide_roundabout(tmp_path)
    (tmp_path / "sub.yaml").write_text("name: bc-small\nauthors: [A]\nagent: {method: bc}\n"
                                       "suite: smoke\nseeds: 1\n")
    sub = submissions.load_submission(tmp_path / "sub.yaml")
    first = dataclasses.replace(sub.suite.scenarios[0], name=str(file))
    sub = dataclasses.replace(sub, suite=dataclasses.replace(
        sub.suite, scenarios=(first, *sub.suite.scenarios[1:])))
    with pytest.raises(datasets.DatasetError, match=r"action\.steer_max: the expert crashed"):
        submissions.conformance(sub)
