"""The peer side of ``roadmimic perf peer``: the ``imitation`` library (Gleave et al. 2022) on
CartPole-v1 with the same scripted expert, run by the Python of a separate environment.

imitation 1.0.1 needs gymnasium 0.29, which roadmimic's environment cannot have, so this file is
run as a script by that environment's interpreter and imports nothing of roadmimic. It prints one
JSON object: for each method, training wall seconds (evaluations excluded), env steps and the
deterministic return. The settings follow imitation's documented examples (GAIL: PPO generator,
``BasicRewardNet`` with a running norm; DAgger: ``SimpleDAggerTrainer`` with BC; BC: ``bc.BC``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch

torch.set_num_threads(1)


def expert_action(obs: np.ndarray) -> np.ndarray:
    """The linear CartPole controller of ``roadmimic.agents.adapters.cartpole_expert``."""
    x, x_dot, theta, theta_dot = (obs[..., i] for i in range(4))
    return (10.0 * theta + 2.0 * theta_dot + 0.1 * x + 0.5 * x_dot > 0).astype(np.int64)


def mean_return(policy, episodes: int = 10, seed: int = 777) -> float:
    env = gym.make("CartPole-v1")
    total = 0.0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done = False
        while not done:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, term, trunc, _ = env.step(int(action))
            total += reward
            done = term or trunc
    return total / episodes


def warm_up() -> None:
    """torch imports its compiler stack (seconds) when the first optimizer is made: both sides
    pay that before their clocks start, so neither time includes it."""
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def main() -> None:
    # imitation's trainers log to a new /tmp/imitation-<time> folder unless given a logger:
    # theirs go to one temporary folder of ours, removed at the end
    with tempfile.TemporaryDirectory(prefix="roadmimic-peer-") as logs:
        _main(logs)


def _main(logs: str) -> None:
    from imitation.algorithms import bc
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.algorithms.dagger import SimpleDAggerTrainer
    from imitation.data import rollout
    from imitation.data.wrappers import RolloutInfoWrapper
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util import logger as imit_logger
    from imitation.util.networks import RunningNorm
    from imitation.util.util import make_vec_env
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.ppo import MlpPolicy

    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gail-max-steps", type=int, default=400_000)
    parser.add_argument("--dagger-steps", type=int, default=8_000)
    parser.add_argument("--demo-episodes", type=int, default=10)
    parser.add_argument("--methods", default="bc,dagger,gail")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    log = imit_logger.configure(folder=logs, format_strs=[])

    venv = make_vec_env("CartPole-v1", rng=rng, n_envs=8,
                        post_wrappers=[lambda env, _: RolloutInfoWrapper(env)])

    class Expert(BasePolicy):
        def __init__(self):
            super().__init__(venv.observation_space, venv.action_space)

        def _predict(self, observation, deterministic=False):
            return torch.as_tensor(expert_action(observation.numpy()))

    expert = Expert()
    demos = rollout.rollout(expert, venv, rollout.make_sample_until(
        min_episodes=args.demo_episodes), rng=rng)
    transitions = rollout.flatten_trajectories(demos)
    out: dict[str, dict] = {}
    methods = args.methods.split(",")
    warm_up()

    if "bc" in methods:
        start = time.perf_counter()
        trainer = bc.BC(observation_space=venv.observation_space,
                        action_space=venv.action_space, demonstrations=transitions, rng=rng,
                        custom_logger=log)
        trainer.train(n_epochs=10)
        seconds = time.perf_counter() - start
        out["bc"] = {"seconds": seconds, "env_steps": 0,
                     "return": mean_return(trainer.policy)}

    if "dagger" in methods:
        with tempfile.TemporaryDirectory(prefix="roadmimic-peer-") as tmp:
            trainer = bc.BC(observation_space=venv.observation_space,
                            action_space=venv.action_space, rng=rng, custom_logger=log)
            dagger = SimpleDAggerTrainer(venv=venv, scratch_dir=tmp, expert_policy=expert,
                                         bc_trainer=trainer, rng=rng, custom_logger=log)
            start = time.perf_counter()
            dagger.train(args.dagger_steps)
            seconds = time.perf_counter() - start
            out["dagger"] = {"seconds": seconds, "env_steps": int(dagger._all_demos and sum(
                len(t) for t in dagger._all_demos)), "return": mean_return(dagger.policy)}

    if "gail" in methods:
        learner = PPO(env=venv, policy=MlpPolicy, batch_size=64, ent_coef=0.0,
                      learning_rate=0.0004, gamma=0.95, n_epochs=5, seed=args.seed)
        reward_net = BasicRewardNet(observation_space=venv.observation_space,
                                    action_space=venv.action_space,
                                    normalize_input_layer=RunningNorm)
        gail = GAIL(demonstrations=demos, demo_batch_size=1024, gen_replay_buffer_capacity=512,
                    n_disc_updates_per_round=8, venv=venv, gen_algo=learner,
                    reward_net=reward_net, allow_variable_horizon=True, custom_logger=log)
        state = {"eval": 0.0, "reached": None, "steps": 0}
        start = time.perf_counter()

        def callback(round_: int) -> None:
            t0 = time.perf_counter()
            state["steps"] = (round_ + 1) * gail.gen_train_timesteps
            if state["reached"] is None and mean_return(learner.policy) >= 500:
                state["reached"] = t0 - start - state["eval"]
                raise StopIteration
            state["eval"] += time.perf_counter() - t0

        try:
            gail.train(args.gail_max_steps, callback=callback)
        except StopIteration:
            pass
        out["gail"] = {"seconds_to_500": state["reached"], "env_steps": state["steps"],
                       "return": mean_return(learner.policy)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
