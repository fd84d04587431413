"""`roadmimic scenarios learnability` and the expert rules it attributes misses to."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roadmimic import envs
from roadmimic.bench.cli import main
from roadmimic.bench.harness import learnability
from roadmimic.envs.actions import ActionCodec
from roadmimic.envs.highway import expert as highway_expert
from roadmimic.envs.sumo import expert as sumo_expert

LANE = ActionCodec({"mode": "accel_lane", "accel_bins": 10, "accel_range": [-6.0, 3.0]})


def test_learnability_report_on_a_short_ring(short_scenario, capsys):
    path = short_scenario("ring", 10)
    assert main(["scenarios", "learnability", str(path), "--episodes", "1,3", "--held-out",
                 "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [(r["learner"], r["episodes"]) for r in report["rows"]] == [
        ("bc", 1), ("knn", 1), ("bc", 3), ("knn", 3)]
    assert [r["transitions"] for r in report["rows"]] == [80, 80, 240, 240]  # 4 cars x 20 steps
    assert report["held_out"]["states"] == 80
    for r in report["rows"]:
        assert 0 <= r["exact"] <= r["accel_exact"] <= 1 and r["accel_error"] >= 0
        # within tolerance is never stricter than exact agreement of the bins
        assert r["within_tolerance"] >= r["exact"]
        # both learn, even from one episode: a random command is within tolerance ~4% of the time
        assert r["within_tolerance"] > 0.5, r
    # the ring's expert is a car-follower a learner can copy from its observation
    assert report["ceiling"]["within_tolerance"] > 0.9
    # SUMO can say which rule made each held-out command
    by_rule = report["misses_by_rule"]
    assert sum(r["states"] for r in by_rule["acceleration"]) == 80
    assert {r["rule"] for r in by_rule["acceleration"]} <= set(
        sumo_expert.RULES["acceleration"])
    assert {r["rule"] for r in by_rule["lateral"]} == {"keep"}  # one lane: never a change


@pytest.mark.parametrize("episodes", ["10,forty", "0,10", ""])
def test_learnability_refuses_bad_sizes(episodes, capsys):
    assert main(["scenarios", "learnability", "ring", "--episodes", episodes]) == 2
    err = capsys.readouterr().err
    assert "--episodes" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_score_and_attribution_by_hand():
    labels = np.array([[6, 1], [6, 1], [6, 1], [6, 1]])
    commands = np.array([[0.0, 0], [0.4, 0], [0.0, 0], [0.0, 0]])
    predicted = np.array([[6, 1], [7, 1], [8, 1], [6, 0]])
    s = learnability.score(predicted, labels, commands, LANE)
    assert s["exact"] == 0.25 and s["accel_exact"] == 0.5 and s["lane_exact"] == 0.75
    assert s["within_tolerance"] == 0.5  # 0.6 m/s² off the expert's 0.4 is within, 2 m/s² not
    assert s["one_bin_off"] == 0.5  # of the two bin misses, one is one bin off
    rules = [("idm_follow", "keep"), ("idm_follow", "keep"), ("cutting_in", "keep"),
             ("idm_free", "mobil")]
    by = learnability.attribute_misses(predicted, labels, commands, rules, LANE)
    assert by["acceleration"][0] == {"rule": "cutting_in", "states": 1, "misses": 1,
                                     "miss_rate": 1.0, "share_of_misses": 1.0}
    assert [r["misses"] for r in by["acceleration"]] == [1, 0, 0]
    assert by["lateral"][0]["rule"] == "mobil" and by["lateral"][0]["misses"] == 1


def test_highway_expert_names_a_rule_for_every_command_it_gives():
    env = envs.make("highway", seed=0)
    try:
        env.reset(seed=0)
        oracle = envs.expert_for(env)
        seen = set()
        for _ in range(15):
            labels = oracle.label()
            rules = oracle.rules(list(env.agents))
            assert set(rules) == set(env.agents)
            for accel_rule, lateral_rule in rules.values():
                assert accel_rule in highway_expert.RULES["acceleration"]
                assert lateral_rule in highway_expert.RULES["lateral"]
                seen.add(accel_rule)
            env.step(labels)
        assert "idm_follow" in seen  # dense traffic: following someone
    finally:
        env.close()
