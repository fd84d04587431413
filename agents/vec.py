"""Per-vehicle ParallelEnvs as a stable-baselines3 VecEnv, for PPO with one shared policy.

Every possible agent of every env is a *slot* of the VecEnv (parameter sharing, as in PS-GAIL).
Vehicles come and go, so at any step some slots are empty: an empty slot gets a zero observation
and reports ``done`` every step (so a vehicle that later takes the slot starts a fresh episode in
SB3's eyes). ``acting`` says which slots held a live vehicle for the observation the policy just
acted on; ``MaskedRolloutBuffer`` drops the other rows from every gradient update, so transitions
of absent vehicles never reach PPO's loss. When an env's episode ends it is reset in place.

``LearnedReward`` swaps the env's reward for a learned one, r(s, a, s'), and keeps the live
transitions it saw, which the adversarial methods train their discriminators on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from roadmimic.agents.data.transitions import Transitions


class SlotVecEnv(VecEnv):
    """``envs`` (ParallelEnvs sharing spaces) as one VecEnv, one slot per possible agent."""

    def __init__(self, envs: Sequence[Any], seed: int = 0):
        self.envs = list(envs)
        first = self.envs[0]
        agent0 = first.possible_agents[0]
        self.slots: list[tuple[int, str]] = [(i, a) for i, env in enumerate(self.envs)
                                             for a in env.possible_agents]
        self.slot_of = {s: k for k, s in enumerate(self.slots)}
        super().__init__(len(self.slots), first.observation_space(agent0),
                         first.action_space(agent0))
        self._seed = seed
        self._obs = np.zeros((self.num_envs, *self.observation_space.shape), np.float32)
        self.live = np.zeros(self.num_envs, bool)  # slot holds a live vehicle in self._obs
        self.acting = self.live.copy()  # ... in the observation the last actions answered
        self._actions: np.ndarray | None = None
        self._return = np.zeros(self.num_envs)  # env reward of each slot's current vehicle
        self.finished_returns: list[float] = []  # of vehicles that ended, oldest first

    # --- VecEnv ---------------------------------------------------------------------------------

    def reset(self) -> np.ndarray:
        self._return[:] = 0.0
        self._obs[:] = 0.0
        self.live[:] = False
        for i, env in enumerate(self.envs):
            obs, _ = env.reset(seed=self._seed + i)
            self._place(i, obs)
        self.acting = self.live.copy()
        return self._obs.copy()

    def _place(self, i: int, obs: dict[str, np.ndarray]) -> None:
        for agent, o in obs.items():
            k = self.slot_of[(i, agent)]
            self._obs[k] = o
            self.live[k] = True

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        n = self.num_envs
        rewards = np.zeros(n, np.float32)
        dones = ~self.live  # empty slots are 'done' every step
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        self.acting = self.live.copy()
        new_obs = np.zeros_like(self._obs)
        new_live = np.zeros(n, bool)
        for i, env in enumerate(self.envs):
            acts = {a: self._actions[self.slot_of[(i, a)]] for a in env.agents}
            obs, rew, term, trunc, info = env.step(acts)
            for agent, o in obs.items():
                k = self.slot_of[(i, agent)]
                ended = term.get(agent, False) or trunc.get(agent, False)
                if agent not in acts:  # arrived this step: its first observation
                    new_obs[k], new_live[k] = o, True
                    continue
                rewards[k] = rew[agent]
                self._return[k] += rew[agent]
                infos[k] = {"record": info[agent].get("record")}
                if ended:
                    dones[k] = True
                    self.finished_returns.append(float(self._return[k]))
                    self._return[k] = 0.0
                    infos[k]["terminal_observation"] = o
                    infos[k]["TimeLimit.truncated"] = bool(trunc.get(agent)) and not term.get(agent)
                else:
                    new_obs[k], new_live[k] = o, True
            if not env.agents:  # the episode is over: start the next one in place
                obs, _ = env.reset()
                for agent, o in obs.items():
                    k = self.slot_of[(i, agent)]
                    new_obs[k], new_live[k] = o, True
        self._obs, self.live = new_obs, new_live
        return new_obs.copy(), rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def seed(self, seed: int | None = None) -> list[None]:
        if seed is not None:
            self._seed = int(seed)
        return [None] * self.num_envs

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name, None)] * len(self._indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        raise NotImplementedError("SlotVecEnv slots are agents, not envs")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._indices(indices))

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)


class MaskedRolloutBuffer(RolloutBuffer):
    """SB3's rollout buffer that remembers which rows came from live vehicles (``slots.acting`` at
    ``add`` time) and yields only those rows to PPO's update."""

    def __init__(self, *args, slots: SlotVecEnv, **kwargs):
        self.slots = slots
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        self.valid = np.zeros((self.buffer_size, self.n_envs), bool)
        super().reset()

    def add(self, *args, **kwargs) -> None:
        self.valid[self.pos] = self.slots.acting
        super().add(*args, **kwargs)

    def get(self, batch_size: int | None = None):
        assert self.full, "the rollout is not complete"
        keep = np.flatnonzero(self.valid.reshape(-1, order="F"))  # swap_and_flatten's order
        if not self.generator_ready:
            for name in ("observations", "actions", "values", "log_probs", "advantages",
                         "returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
            self.generator_ready = True
        indices = keep[np.random.permutation(len(keep))]
        batch_size = batch_size or len(indices)
        for start in range(0, len(indices), batch_size):
            yield self._get_samples(indices[start:start + batch_size])


class LearnedReward(VecEnvWrapper):
    """Replaces rewards with ``reward_fn(obs, actions, next_obs) -> (n,)`` and keeps the live
    transitions in ``transitions()`` for discriminator training (cleared by ``take``)."""

    def __init__(self, venv: SlotVecEnv,
                 reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]):
        super().__init__(venv)
        self.reward_fn = reward_fn
        self._last_obs: np.ndarray | None = None
        self._seen: list[tuple[np.ndarray, ...]] = []
        self._age = np.zeros(venv.num_envs, np.int64)  # steps of each slot's current vehicle
        self._traj = np.arange(venv.num_envs)  # trajectory id of each slot's current vehicle
        self._next_traj = venv.num_envs

    def reset(self) -> np.ndarray:
        self._last_obs = self.venv.reset()
        self._age[:] = 0
        return self._last_obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        self.venv.step_async(actions)

    def step_wait(self):
        obs, _, dones, infos = self.venv.step_wait()
        live = self.venv.acting
        next_obs = obs.copy()
        for k in np.flatnonzero(dones & live):
            next_obs[k] = infos[k]["terminal_observation"]
        rewards = np.zeros(len(obs), np.float32)
        if live.any():
            rewards[live] = self.reward_fn(self._last_obs[live], self._actions[live],
                                           next_obs[live])
            term = dones[live] & ~np.array([bool(infos[k].get("TimeLimit.truncated"))
                                            for k in np.flatnonzero(live)])
            self._seen.append((self._last_obs[live], self._actions[live], next_obs[live], term,
                               self._traj[live].copy(), self._age[live].copy()))
        self._age[live] += 1
        ended = np.flatnonzero(dones & live)  # the next vehicle in these slots starts afresh
        self._age[ended] = 0
        self._traj[ended] = self._next_traj + np.arange(len(ended))
        self._next_traj += len(ended)
        self._last_obs = obs
        return obs, rewards, dones, infos

    def take(self) -> Transitions:
        """The live transitions seen since the last call; a trajectory that began in an earlier
        rollout keeps its id and its ``step`` counts from its true start."""
        if not self._seen:  # every slot stayed empty
            raise RuntimeError("the rollout saw no live vehicle")
        obs, acts, nxt, term, traj, age = (np.concatenate(x) for x in zip(*self._seen))
        self._seen = []
        return Transitions(obs=obs, actions=acts, next_obs=nxt, done=term, traj=traj, step=age)


def make_ppo(venv: VecEnv, slots: SlotVecEnv, *, seed: int, n_steps: int, batch_size: int,
             n_epochs: int, learning_rate: float, gamma: float, gae_lambda: float,
             ent_coef: float, net_arch: tuple[int, ...]) -> PPO:
    """SB3 PPO over slot envs, with the masked buffer; one process, CPU, seeded."""
    return PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=batch_size, n_epochs=n_epochs,
               learning_rate=learning_rate, gamma=gamma, gae_lambda=gae_lambda,
               ent_coef=ent_coef, seed=seed, device="cpu", verbose=0,
               policy_kwargs={"net_arch": list(net_arch), "activation_fn": torch.nn.Tanh},
               rollout_buffer_class=MaskedRolloutBuffer,
               rollout_buffer_kwargs={"slots": slots})


def policy_actions(policy: Any, obs: np.ndarray, deterministic: bool) -> np.ndarray:
    """Batched actions from an SB3 ``ActorCriticPolicy`` (clipped to a Box action space)."""
    with torch.no_grad():
        actions = policy._predict(torch.as_tensor(obs, dtype=torch.float32),
                                  deterministic=deterministic).numpy()
    if isinstance(policy.action_space, spaces.Box):
        actions = np.clip(actions, policy.action_space.low, policy.action_space.high)
    return actions
