"""bench.scoring.evaluation on hand-built rollouts: what the run metrics read off paired trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from roadmimic.bench.scoring import evaluation, metrics
from roadmimic.data.rollout import Rollouts
from roadmimic.data.transitions import Transitions
from roadmimic.envs.actions import (
    ActionCodec,
    action_mistakes,
    command_errors,
    possible_lane_changes,
)

# 10 bins over [-6, 3]: bin i is i - 6 m/s²; lane action 0 left, 1 keep, 2 right
LANE = ActionCodec({"mode": "accel_lane", "accel_bins": 10, "accel_range": [-6.0, 3.0]})
STEER = ActionCodec({"mode": "accel_steer", "accel_range": [-6.0, 3.0], "steer_max": 0.3})


def _rollouts(actions: list, labels: list, ends: list[str], records: list | None = None,
              commands: list | None = None) -> Rollouts:
    traj = np.concatenate([[k] * len(a) for k, a in enumerate(actions)])
    step = np.concatenate([np.arange(len(a)) for a in actions])
    n = len(traj)
    acts = np.concatenate([np.asarray(a).reshape(len(a), -1) for a in actions])
    labs = np.concatenate([np.asarray(lab).reshape(len(lab), -1) for lab in labels])
    t = Transitions(obs=np.zeros((n, 1), np.float32), actions=acts,
                    next_obs=np.zeros((n, 1), np.float32), done=np.zeros(n, bool), traj=traj,
                    step=step)
    return Rollouts(t, labs, [0.0] * len(actions), ends, [1.0] * len(actions), 1,
                    [(0, f"agent_{k}") for k in range(len(actions))],
                    [r for track in records for r in track] if records is not None else None,
                    commands=np.concatenate(commands, dtype=float) if commands else None)


def test_commands_decode_many_actions_into_physical_units():
    np.testing.assert_array_equal(LANE.commands(np.array([[0, 0], [6, 1], [9, 2]])),
                                  [[-6.0, 1.0], [0.0, 0.0], [3.0, -1.0]])
    for action in ([3, 0], [7, 2]):  # the batch agrees with decode, one action at a time
        assert tuple(LANE.commands(np.array([action]))[0]) == LANE.decode(np.array(action))
    with pytest.raises(ValueError, match="not in"):
        LANE.commands(np.array([[10, 1]]))
    # Box: -1..1 -> -6..3 m/s² and -0.3..0.3 rad; outside the box clipped as decode clips
    np.testing.assert_allclose(STEER.commands(np.array([[-1.0, 0.5], [1.0, -1.0], [3.0, 2.0]])),
                               [[-6.0, 0.15], [3.0, -0.3], [3.0, 0.3]])


def test_action_errors_in_physical_units_and_the_tolerances():
    # the expert's unquantised acceleration vs a learner's bin: 0.4 m/s² off (the nearest bin),
    # 0.6 off (the next bin, the expert 0.1 from the edge between them), 1.0 off (a whole bin
    # from the expert's bin centre), and a lane mismatch
    learner = LANE.commands(np.array([[6, 1], [7, 1], [7, 1], [6, 0]]))
    expert = np.array([[0.4, 0.0], [0.4, 0.0], [0.0, 0.0], [0.0, 0.0]])
    e = command_errors(learner, expert, "accel_lane")
    np.testing.assert_allclose(e["accel"], [0.4, 0.6, 1.0, 0.0])
    np.testing.assert_array_equal(e["lane"], [0, 0, 0, 1])
    assert "steer" not in e
    # exact agreement of the bins would count rows 1 and 2 alike (both are one bin off)
    assert action_mistakes(e).tolist() == [False, False, True, True]
    assert action_mistakes(e, accel_tolerance=1.0).tolist() == [False, False, False, True]
    # the codec decodes both sides; without unquantised commands it compares the bins
    labels = np.array([[6, 1]] * 4)
    actions = np.array([[6, 1], [7, 1], [8, 1], [6, 0]])
    assert LANE.mistakes(actions, labels).tolist() == [False, True, True, True]
    assert LANE.mistakes(actions, labels, expert).tolist() == [False, False, True, True]

    # steering: 0.04 rad off is within 0.05 rad, 0.06 rad is not; acceleration 0.7 m/s² is fine
    learner = np.array([[0.0, 0.04], [0.0, -0.06], [0.7, 0.0]])
    expert = np.zeros((3, 2))
    e = command_errors(learner, expert, "accel_steer")
    np.testing.assert_allclose(e["steer"], [0.04, 0.06, 0.0])
    np.testing.assert_allclose(e["accel"], [0.0, 0.0, 0.7])
    assert action_mistakes(e).tolist() == [False, True, False]
    with pytest.raises(ValueError, match="mode"):
        command_errors(learner, expert, "steer")


def test_a_lane_change_toward_no_lane_is_the_keep_the_simulator_makes_of_it():
    """Both simulators ignore a change toward a side without a lane, so there it is a keep:
    a learner asking for one where the expert keeps its lane is not wrong, and one keeping its
    lane where the expert changes is, as is a change the road allows but the expert does not
    make. Without side lanes the commands compare as given."""
    # (left, right) lanes: none; left only; right only; both
    sides = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [0, 0], [1, 1]], dtype=bool)
    np.testing.assert_array_equal(
        possible_lane_changes(np.array([1, 1, 1, -1, -1, 0]), sides), [0, 1, 0, -1, 0, 0])
    learner = np.array([[0.0, 1], [0.0, -1], [0.0, 1], [0.0, 0], [0.0, -1], [0.0, 1]])
    expert = np.array([[0.0, 0], [0.0, 0], [0.0, 0], [0.0, 1], [0.0, 0], [0.0, 0]])
    e = command_errors(learner, expert, "accel_lane", sides)
    np.testing.assert_array_equal(e["lane"], [0, 0, 0, 1, 0, 1])
    np.testing.assert_array_equal(command_errors(learner, expert, "accel_lane")["lane"],
                                  [1, 1, 1, 1, 1, 1])
    actions = np.array([[6, 0], [6, 2], [6, 0], [6, 1], [6, 2], [6, 0]])  # 0 left, 2 right
    labels = np.array([[6, 1]] * 6)
    assert LANE.mistakes(actions, labels, side_lanes=sides).tolist() == [
        False, False, False, False, False, True]
    with pytest.raises(ValueError, match="side lanes"):
        command_errors(learner, expert, "accel_lane", sides[:2])


def test_on_a_one_lane_ring_asking_for_lane_changes_is_no_mistake(short_scenario):
    """On SUMO's one-lane ring every lane change is ignored: a learner that drives the expert's
    accelerations and asks to change lanes at every step drives as the expert does, and the
    evaluation counts no mistake; its exact agreement still shows the other lane action."""
    from roadmimic import envs
    from roadmimic.data.rollout import collect

    env = envs.make(short_scenario("ring", 10), seed=0)
    lefty = {}
    try:
        def drive(obs, labels):
            lefty.update({a: np.array([labels[a][0], 0]) for a in obs})  # 0: change left
            return {a: lefty[a] for a in obs}

        roll = collect(env, drive, episodes=1, seed=1000, oracle=envs.expert_for(env))
    finally:
        env.close()
    assert roll.side_lanes is not None and not roll.side_lanes.any()  # one lane, no side
    actions = roll.transitions.actions
    assert (actions[:, 1] == 0).all() and (roll.labels[:, 1] == 1).all()
    assert not env.codec.mistakes(actions, roll.labels, roll.commands, roll.side_lanes).any()
    assert env.codec.mistakes(actions, roll.labels, roll.commands).all()  # as commanded


def test_a_crash_keeps_counting_as_mistakes_until_the_longest_trajectory():
    # vehicle 0 drives 4 steps within tolerance (one bin above an expert at 0.4 m/s² at age 1);
    # vehicle 1 is 2.6 m/s² off at age 1 and crashes at age 2
    roll = _rollouts([[[6, 1], [7, 1], [6, 1], [6, 1]], [[6, 1], [9, 1]]],
                     [[[6, 1]] * 4, [[6, 1]] * 2], ["horizon", "collision"],
                     commands=[[[0, 0], [0.4, 0], [0, 0], [0, 0]], [[0, 0], [0.4, 0]]])
    per = evaluation.mistakes_by_trajectory(roll, LANE)
    assert [m.tolist() for m in per] == [[0, 0, 0, 0], [0, 1, 1, 1]]
    # J(t): e = (0, 0.5, 0.5, 0.5) → cumulative 0, 0.5, 1, 1.5 — the crash compounds
    assert metrics.mistakes_so_far(per).tolist() == [0.0, 0.5, 1.0, 1.5]


def test_a_vehicle_that_leaves_normally_is_not_padded():
    roll = _rollouts([[[6, 1]] * 3, [[6, 2]]], [[[6, 1]] * 3, [[6, 2]]], ["horizon", "arrived"])
    assert [m.tolist() for m in evaluation.mistakes_by_trajectory(roll, LANE)] == [[0, 0, 0], [0]]


def test_steering_mistakes_count_past_the_steering_tolerance():
    # normalised steering 0.1 = 0.03 rad (within), 0.3 = 0.09 rad (a mistake)
    roll = _rollouts([[[0.0, 0.1], [0.0, 0.3]]], [[[0.0, 0.0], [0.0, 0.0]]], ["horizon"])
    assert [m.tolist() for m in evaluation.mistakes_by_trajectory(roll, STEER)] == [[0, 1]]


def _record(x: float, y: float = 0.0, speed: float = 10.0) -> dict:
    return {"x": x, "y": y, "heading": 0.0, "speed": speed, "accel": 0.0, "lane_index": 0,
            "lane_offset": 0.0, "length": 5.0, "width": 2.0, "leader_id": "", "gap": math.inf,
            "collided": False, "off_road": False}


def _pair(learner_y, expert_len: int, learner_end: str, codec: ActionCodec = LANE,
          on_policy=None, predicted=None) -> evaluation.PairedRollouts:
    """One vehicle; the expert drives along y = 0 at 10 m/s (policy step 1 s), the learner the
    same but at lateral offsets ``learner_y``."""
    n = len(learner_y)
    keep = [6, 1]
    learner = _rollouts([on_policy[0] if on_policy else [keep] * n],
                        [on_policy[1] if on_policy else [keep] * n], [learner_end],
                        [[_record(10.0 * t, y) for t, y in enumerate(learner_y)]])
    expert = _rollouts([[keep] * expert_len], [[keep] * expert_len], ["horizon"],
                       [[_record(10.0 * t) for t in range(expert_len)]])
    predicted = np.asarray(predicted if predicted is not None else [keep] * expert_len)
    return evaluation.PairedRollouts(learner, expert, predicted, 1.0, codec)


def test_position_error_growing_as_t_squared_has_beta_two():
    ages = np.arange(16)
    y = 0.1 * (ages + 1.0) ** 2  # a constant lateral acceleration offset: error ∝ t²
    m, curves = evaluation.split_metrics(_pair(y, 16, "horizon"), horizons=(1, 2, 4, 8, 16))
    np.testing.assert_allclose([m[f"position_rmse_{h}s"] for h in (1, 2, 4, 8, 16)],
                               [0.1, 0.4, 1.6, 6.4, 25.6])
    assert m["rmse_beta"] == pytest.approx(2.0) and m["rmse_beta_r2"] == pytest.approx(1.0)
    assert curves["position_rmse"][-1] == pytest.approx(25.6)


def test_a_failed_learner_stands_where_it_failed_for_the_rest_of_the_pair():
    # the learner crashes after 3 steps at x = 20; the expert drives on to x = 70
    m, _ = evaluation.split_metrics(_pair([0.0, 0.0, 0.0], 8, "collision"), horizons=(2, 4, 8))
    assert m["position_rmse_2s"] == 0.0
    assert m["position_rmse_4s"] == pytest.approx(10.0)  # expert at 30, learner stayed at 20
    assert m["position_rmse_8s"] == pytest.approx(50.0)
    assert m["speed_rmse_8s"] == pytest.approx(10.0)  # standing still vs 10 m/s
    # a learner that arrives early is not padded: no pair reaches 8 s
    m, _ = evaluation.split_metrics(_pair([0.0, 0.0, 0.0], 8, "arrived"), horizons=(2, 4, 8))
    assert math.isnan(m["position_rmse_8s"])


def test_shift_metrics_use_physical_errors_and_keep_exact_agreement():
    # on its own states the learner is one bin above the expert's bin twice — once with the
    # expert near the edge (within tolerance), once at the bin centre — and 3 bins off once; on
    # the expert's states it predicts a lane change once and is exact otherwise
    own = ([[7, 1], [7, 1], [9, 1], [6, 1]], [[6, 1], [6, 1], [6, 1], [6, 1]])
    pair = _pair([0.0] * 4, 4, "horizon", on_policy=own,
                 predicted=[[6, 1], [6, 0], [6, 1], [6, 1]])
    pair.learner.commands = np.array([[0.45, 0], [0.0, 0], [0.0, 0], [0.0, 0]])
    m, _ = evaluation.split_metrics(pair, horizons=(1, 2, 4))
    assert m["error_on_policy"] == pytest.approx(0.5)  # the whole-bin and the 3-bin misses
    assert m["agreement_on_policy"] == pytest.approx(0.25)  # the same bin once in four
    assert m["accel_error_on_policy"] == pytest.approx((0.55 + 1 + 3 + 0) / 4)
    assert m["lane_error_on_policy"] == 0.0
    assert m["error_expert_states"] == pytest.approx(0.25)
    assert m["lane_error_expert_states"] == pytest.approx(0.25)
    assert m["agreement_expert_states"] == pytest.approx(0.75)
    assert m["shift_ratio"] == pytest.approx((0.5 + 0.01) / (0.25 + 0.01))
    assert math.isnan(m["steer_error_on_policy"])


@pytest.mark.parametrize("name, horizon", [("merge", 20), ("highway", 4), ("ring", 4)])
def test_the_expert_makes_no_mistakes_against_its_own_commands(name, horizon, short_scenario):
    """Its action is its command quantised (accel_lane) or held to the steering limit
    (accel_steer: on the merge the expert asks for up to 1.05 rad, steer_max is 0.3), never a
    mistake."""
    from roadmimic import envs
    from roadmimic.data.rollout import collect

    env = envs.make(short_scenario(name, horizon), seed=0)
    try:
        roll = collect(env, lambda obs, labels: labels, episodes=1, seed=1000,
                       oracle=envs.expert_for(env))
    finally:
        env.close()
    assert roll.commands is not None and len(roll.commands) == len(roll.labels) > 0
    assert not env.codec.mistakes(roll.transitions.actions, roll.labels, roll.commands).any()


def test_compounding_pairs_each_vehicle_with_itself_where_vehicles_depart_in_another_order():
    """On onramp (SUMO flows) how the controlled cars drive changes when, and whether, later
    ones get onto the road, so the n-th vehicle to appear is not the same car in the learner's
    and the expert's rollouts. Paired by the simulator's vehicle, each learner track starts on
    the road part its expert track does, the ramp or the main road, and most at the same point
    (paired by order of appearance, ramp cars were measured against main-road ones: 77 m of
    position error after 1 s). The rest SUMO inserted otherwise, in the traffic each rollout
    made (docs/metrics.md)."""
    from roadmimic import agents, envs

    env = envs.make("onramp", split="train", seed=0)
    try:
        pair = evaluation.paired_rollouts(env, agents.METHODS["constant_velocity"](seed=0),
                                          episodes=1, seed=5)
    finally:
        env.close()
    learner, expert = evaluation._tracks(pair.learner), evaluation._tracks(pair.expert)
    # the premise: not the same cars get onto the road (within the horizon) in the two
    assert set(learner) != set(expert)
    both = [k for k in learner if k in expert]
    assert len(both) >= 8
    on_ramp = {k: (learner[k]["y"][0] < -20, expert[k]["y"][0] < -20) for k in both}
    assert any(a for a, _ in on_ramp.values()) and all(a == b for a, b in on_ramp.values())
    start_gap = [np.hypot(learner[k]["x"][0] - expert[k]["x"][0],
                          learner[k]["y"][0] - expert[k]["y"][0]) for k in both]
    assert sum(g < 0.5 for g in start_gap) >= 0.6 * len(both), start_gap
    m, _ = evaluation.split_metrics(pair, horizons=(1, 2))
    assert m["position_rmse_1s"] < 20
