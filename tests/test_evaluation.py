"""bench.evaluation on hand-built rollouts: what the run metrics read off paired trajectories."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from roadmimic.agents.data.rollout import Rollouts
from roadmimic.agents.data.transitions import Transitions
from roadmimic.bench import evaluation, metrics


def _rollouts(actions: list[list[int]], labels: list[list[int]], ends: list[str]) -> Rollouts:
    traj = np.concatenate([[k] * len(a) for k, a in enumerate(actions)])
    step = np.concatenate([np.arange(len(a)) for a in actions])
    n = len(traj)
    t = Transitions(obs=np.zeros((n, 1), np.float32), actions=np.concatenate(actions),
                    next_obs=np.zeros((n, 1), np.float32), done=np.zeros(n, bool), traj=traj,
                    step=step)
    return Rollouts(t, np.concatenate(labels), [0.0] * len(actions), ends, [0.0] * len(actions),
                    1, [(0, f"agent_{k}") for k in range(len(actions))])


def test_a_crash_keeps_counting_as_mistakes_until_the_longest_trajectory():
    space = spaces.Discrete(3)
    # vehicle 0 drives 4 steps without a mistake; vehicle 1 errs once and crashes at age 2
    roll = _rollouts([[0, 0, 0, 0], [1, 1]], [[0, 0, 0, 0], [1, 0]], ["horizon", "collision"])
    per = evaluation.mistakes_by_trajectory(roll, space)
    assert [m.tolist() for m in per] == [[0, 0, 0, 0], [0, 1, 1, 1]]
    # J(t): e = (0, 0.5, 0.5, 0.5) → cumulative 0, 0.5, 1, 1.5 — the crash compounds
    assert metrics.mistakes_so_far(per).tolist() == [0.0, 0.5, 1.0, 1.5]


def test_a_vehicle_that_leaves_normally_is_not_padded():
    space = spaces.Discrete(3)
    roll = _rollouts([[0, 0, 0], [2]], [[0, 0, 0], [2]], ["horizon", "arrived"])
    assert [m.tolist() for m in evaluation.mistakes_by_trajectory(roll, space)] == [[0, 0, 0], [0]]
