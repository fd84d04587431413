"""The RL-based methods learn CartPole-v1 from a scripted expert (return 500) within a stated budget.

Marked ``learning``: minutes of CPU, so not in the default run. ``scripts/test -m learning``.
"""

from __future__ import annotations

import numpy as np
import pytest

from roadmimic.agents import Budget, make_agent
from tests.test_agents import cartpole_task, mean_return

pytestmark = pytest.mark.learning

BUDGET = Budget(env_steps=150_000)  # agent-steps of CartPole per method
PPO = {"envs_per_worker": 8, "rollout_steps": 2048}


@pytest.mark.parametrize("method", ["gail", "gaifo", "airl"])
def test_adversarial_methods_reach_400(method):
    agent = make_agent(method, seed=0, **PPO).train(cartpole_task(budget=BUDGET, episodes=10))
    assert agent.usage.env_steps <= BUDGET.env_steps
    assert mean_return(agent) >= 400


def test_apprenticeship_beats_random_clearly():
    random_return = mean_return(make_agent("random", seed=0).train(cartpole_task()), 20)
    agent = make_agent("apprenticeship", seed=0, **PPO)
    agent.train(cartpole_task(budget=BUDGET, episodes=10))
    assert agent.extra["margins"][-1] < agent.extra["margins"][0]
    assert mean_return(agent) >= 3 * random_return
    assert np.isfinite(agent.reward_weights()).all()
