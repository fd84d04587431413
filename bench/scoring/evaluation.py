"""Closed-loop evaluation of a policy on one scenario split: the paired rollouts every metric
reads, and the metrics of one run (docs/architecture.md#metrics-and-the-theory-they-stand-on).

For each seeded episode the learner drives with the expert labelling every state it visits, and the
expert drives from the same initial state with the learner asked what it would do at each of its
states. Vehicles are paired across the two rollouts by (episode, the simulator's vehicle id, else
the agent id), and trajectories are aligned by age (steps since the vehicle appeared), so a learner
trajectory is compared with the expert's from the same start. Everything except the action errors
is computed from the uniform kinematic records, so the numbers mean the same on highway-env and
SUMO; the action errors are in physical units (``envs.actions`` decodes both sides' actions into
m/s² and lane changes or radians), so they do too.

Failure is absorbing throughout: a learner vehicle that collided or left the road counts a mistake
at every later age (J(t)) and stands where it failed, at speed 0, for the rest of its paired
expert trajectory (position and speed RMSE) — dropping it would leave only the survivors at long
horizons and flatter growth for exactly the policies that compound worst.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from roadmimic import envs
from roadmimic.agents.api import Agent
from roadmimic.agents.spaces import actions_agree
from roadmimic.bench.scoring import metrics
from roadmimic.data.rollout import FAILURES, Rollouts, collect
from roadmimic.envs.actions import ActionCodec, action_mistakes

# [m/s²] the hard-brake threshold (docs/architecture.md#metrics-and-the-theory-they-stand-on)
HARD_BRAKE = -3.0
GAP_CAP = 150.0  # [m] "no leader" and far leaders look alike to the occupancy features
HEADWAY_CAP = 10.0  # [s]
CURVE_POINTS = 60  # J(t) is stored at most at this many ages, for the board's plots
ALPHA_MIN_SPAN = 10.0  # J(t) > 0 over at least a decade of ages for α to be fitted
DEFAULT_HORIZONS = (1.0, 2.0, 4.0, 8.0, 16.0)  # [s]; those a split does not reach are nan

# The version of the figures computed here, recorded in every RunResult: a run whose figures an
# older version computed is measured again (``runner.finished``).
# 2: compounding pairs each car with itself (1 paired the n-th car to appear in each rollout).
# 3: a lane change toward a side with no lane is a keep (``envs.actions.possible_lane_changes``);
#    2 counted it a mistake, though the simulators ignore it.
VERSION = 3


class EvaluationError(ValueError):
    """The policy cannot be evaluated on this scenario (e.g. another action space)."""


@dataclasses.dataclass
class PairedRollouts:
    learner: Rollouts  # learner drives; labels = the expert's action at each of its states
    expert: Rollouts  # expert drives from the same seeds
    predicted: np.ndarray  # the learner's action at each expert row
    policy_step: float  # [s] per env step
    codec: ActionCodec  # the scenario's actions -> commands in physical units


def paired_rollouts(env: envs.RoadmimicEnv, agent: Agent, *, episodes: int, seed: int
                    ) -> PairedRollouts:
    oracle = envs.expert_for(env)
    agent.bind(env)
    learner = collect(env, lambda obs, labels: agent.act(obs), episodes=episodes, seed=seed,
                      oracle=oracle, on_reset=agent.reset, keep_records=True)
    predicted: list[np.ndarray] = []

    def expert_drives(obs, labels):
        mine = agent.act(obs)
        predicted.extend(np.asarray(mine[a]) for a in obs)
        return labels

    expert = collect(env, expert_drives, episodes=episodes, seed=seed, oracle=oracle,
                     on_reset=agent.reset, keep_records=True)
    return PairedRollouts(learner, expert, np.asarray(predicted),
                          float(env.cfg["timing"]["policy_step"]), env.codec)


def _tracks(roll: Rollouts) -> dict[tuple[int, str], dict[str, np.ndarray]]:
    """Per trajectory key, each kinematic record field as an array over age."""
    rows: dict[int, list[dict[str, Any]]] = {}
    for k, record in zip(roll.transitions.traj, roll.records):
        rows.setdefault(int(k), []).append(record)
    out = {}
    for k, recs in rows.items():
        track = {f: np.asarray([r[f] for r in recs]) for f in recs[0]}
        out[roll.keys[k]] = track
    return out


def mistakes_by_trajectory(roll: Rollouts, codec: ActionCodec) -> list[np.ndarray]:
    """Per trajectory, the learner's mistakes by age: an action error past the tolerances of
    ``envs.actions.action_mistakes`` (|Δa| > 0.75 m/s², a lane mismatch, |Δδ| > 0.05 rad)
    against the expert's unquantised command, lane changes as the road allows them, with failure
    absorbing (``Rollouts.absorbing``)."""
    return roll.absorbing(codec.mistakes(roll.transitions.actions, roll.labels, roll.commands,
                                         roll.side_lanes))


def occupancy_features(tracks: dict[Any, dict[str, np.ndarray]]) -> np.ndarray:
    """One row per agent-step: speed, acceleration, lane offset, capped gap ahead and headway."""
    cols = []
    for t in tracks.values():
        gap = np.minimum(t["gap"].astype(float), GAP_CAP)
        speed = t["speed"].astype(float)
        headway = np.where(speed > 0.1, gap / np.maximum(speed, 0.1), HEADWAY_CAP)
        cols.append(np.stack([speed, t["accel"], t["lane_offset"], gap,
                              np.minimum(headway, HEADWAY_CAP)], axis=1))
    return np.concatenate(cols).astype(float)


def _pooled_features(tracks: dict[Any, dict[str, np.ndarray]], dt: float
                     ) -> dict[str, np.ndarray]:
    per = [metrics.kinematic_features(t, dt) for t in tracks.values()]
    return {f: np.concatenate([p[f] for p in per]) for f in metrics.FEATURES}


def _event_rates(tracks: dict[Any, dict[str, np.ndarray]]) -> tuple[float, float]:
    """(hard brakes, lane changes) per agent-step."""
    steps = sum(len(t["speed"]) for t in tracks.values())
    brakes = sum(int(np.sum(t["accel"] <= HARD_BRAKE)) for t in tracks.values())
    changes = sum(int(np.sum(np.diff(t["lane_index"]) != 0)) for t in tracks.values())
    return brakes / max(steps, 1), changes / max(steps, 1)


def _padded(learner: dict[str, np.ndarray], expert: dict[str, np.ndarray], failed: bool
            ) -> tuple[np.ndarray, np.ndarray]:
    """(positions (T, 2), speeds (T,)) of a learner track; a failed one stands where it failed, at
    speed 0, for as long as its paired expert trajectory goes on (failure is absorbing)."""
    xy = np.stack([learner["x"], learner["y"]], 1).astype(float)
    speed = learner["speed"].astype(float)
    extra = len(expert["x"]) - len(xy)
    if failed and extra > 0:
        xy = np.concatenate([xy, np.repeat(xy[-1:], extra, axis=0)])
        speed = np.concatenate([speed, np.zeros(extra)])
    return xy, speed


def age_at(horizon: float, policy_step: float) -> int:
    """The age index (steps since a vehicle appeared, its first record 0) ``horizon`` seconds
    after it appeared."""
    return max(int(round(horizon / policy_step)) - 1, 0)


def paired_tracks(pair: PairedRollouts
                  ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Per vehicle in both rollouts: (learner positions (T, 2), learner speeds, expert positions,
    expert speeds) by age, the learner's padded where it failed (``_padded``): the pairs the
    compounding family compares."""
    return _paired(_tracks(pair.learner), _tracks(pair.expert), pair.learner)


def _paired(lt: dict, et: dict, learner: Rollouts
            ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    ends = dict(zip(learner.keys, learner.ends))
    out = []
    for k in (k for k in lt if k in et):
        xy, speed = _padded(lt[k], et[k], ends[k] in FAILURES)
        out.append((xy, speed, np.stack([et[k]["x"], et[k]["y"]], 1), et[k]["speed"]))
    return out


def _shift_family(learner: Rollouts, expert: Rollouts, predicted: np.ndarray,
                  codec: ActionCodec) -> dict[str, float]:
    """Expert disagreement on the learner's own states vs on held-out expert states: the mistake
    rate past tolerance (the loss), each action component's mean error in physical units (both
    against the expert's unquantised commands), and exact agreement of the quantised actions."""
    on = codec.errors(learner.transitions.actions, learner.labels, learner.commands,
                      learner.side_lanes)
    off = codec.errors(predicted, expert.transitions.actions, expert.commands, expert.side_lanes)
    error_on = float(action_mistakes(on).mean())
    error_off = float(action_mistakes(off).mean())
    m = {"error_on_policy": error_on, "error_expert_states": error_off,
         # add-0.01 smoothing keeps the ratio finite for a learner perfect on expert states
         "shift_ratio": (error_on + 0.01) / (error_off + 0.01)}
    for part in ("accel", "lane", "steer"):
        m[f"{part}_error_on_policy"] = float(on[part].mean()) if part in on else math.nan
        m[f"{part}_error_expert_states"] = float(off[part].mean()) if part in off else math.nan
    space = codec.space
    m["agreement_on_policy"] = float(actions_agree(learner.transitions.actions, learner.labels,
                                                   space).mean())
    m["agreement_expert_states"] = float(actions_agree(predicted, expert.transitions.actions,
                                                       space).mean())
    return m


def split_metrics(pair: PairedRollouts, *, horizons: tuple[float, ...] = DEFAULT_HORIZONS,
                  seed: int = 0) -> tuple[dict[str, float], dict[str, Any]]:
    """(flat metrics, curves for plots) of one split's paired rollouts."""
    learner, expert, dt = pair.learner, pair.expert, pair.policy_step
    m: dict[str, float] = _shift_family(learner, expert, pair.predicted, pair.codec)

    # Compounding error: paired trajectories from the same initial state, aligned by age.
    lt, et = _tracks(learner), _tracks(expert)
    tracks = _paired(lt, et, learner)
    steps = [age_at(h, dt) for h in horizons]
    pos = metrics.horizon_rmse([t[0] for t in tracks], [t[2] for t in tracks], steps)
    spd = metrics.horizon_rmse([t[1] for t in tracks], [t[3] for t in tracks], steps)
    for h, p, s in zip(horizons, pos, spd):
        m[f"position_rmse_{h:g}s"] = float(p)
        m[f"speed_rmse_{h:g}s"] = float(s)
    beta, beta_r2 = metrics.fit_power_law(np.asarray(horizons, dtype=float), pos)
    m.update(rmse_beta=float(beta), rmse_beta_r2=float(beta_r2))
    j = metrics.mistakes_so_far(mistakes_by_trajectory(learner, pair.codec))
    ages = np.arange(1, len(j) + 1)
    # α only where mistakes span a decade of ages: a handful of late ones tell no growth law
    alpha, r2 = metrics.fit_power_law(ages, j, min_span=ALPHA_MIN_SPAN)
    m.update(mistakes_alpha=float(alpha), mistakes_alpha_r2=float(r2),
             mistakes_per_vehicle=float(j[-1]) if len(j) else float("nan"))

    # Occupancy divergence of state features, standardised by the expert's spread.
    fl, fe = occupancy_features(lt), occupancy_features(et)
    mu, sd = fe.mean(0), fe.std(0) + 1e-6
    zl, ze = (fl - mu) / sd, (fe - mu) / sd
    m["mmd2"] = float(metrics.mmd2_rbf(zl, ze, seed=seed))
    m["energy_distance"] = float(metrics.energy_distance(zl, ze, seed=seed))
    m["c2st_auc"] = (float(metrics.c2st_auc(zl, ze, seed=seed))
                     if min(len(zl), len(ze)) >= 10 else float("nan"))

    # Realism: likelihood of the expert's feature values under the learner's histograms.
    learner_features, expert_features = _pooled_features(lt, dt), _pooled_features(et, dt)
    realism = metrics.realism(learner_features, expert_features)
    ceiling = metrics.realism_ceiling(expert_features)
    for f, v in realism.items():
        m[f"realism_{f}"] = float(v)
    m["realism_meta_raw"] = m.pop("realism_meta")
    # The meta-metric weights each feature's likelihood relative to the expert's own ceiling:
    # raw likelihoods of concentrated features (TTC, yaw rate) sit near 1 and would dominate.
    config = metrics.load_realism_config()
    ratios = [(config.features[f].weight, realism[f] / ceiling[f]) for f in metrics.FEATURES
              if np.isfinite(realism[f]) and np.isfinite(ceiling[f]) and ceiling[f] > 0]
    m["realism_meta"] = (float(sum(w * r for w, r in ratios) / sum(w for w, _ in ratios))
                         if ratios and sum(w for w, _ in ratios) > 0 else float("nan"))

    # Safety and task.
    def rate(roll: Rollouts, reason: str) -> float:
        return float(np.mean([e == reason for e in roll.ends]))

    brakes, changes = _event_rates(lt)
    expert_brakes, expert_changes = _event_rates(et)
    m.update(collision_rate=rate(learner, "collision"), off_road_rate=rate(learner, "off_road"),
             hard_brake_rate=brakes, lane_change_rate=changes,
             progress=float(np.mean(learner.distance) / max(np.mean(expert.distance), 1e-9)),
             mean_return=float(np.mean(learner.returns)),
             expert_collision_rate=rate(expert, "collision"),
             expert_hard_brake_rate=expert_brakes, expert_lane_change_rate=expert_changes,
             agent_steps=learner.agent_steps, expert_agent_steps=expert.agent_steps,
             vehicles=len(learner.ends))

    hist = {}
    for f, (lo, hi, bins, _) in config.features.items():
        counts, _ = np.histogram(np.clip(learner_features[f], lo, hi), bins=bins, range=(lo, hi))
        hist[f] = {"range": [lo, hi], "counts": counts.tolist()}
    keep = np.unique(np.linspace(0, len(j) - 1, min(len(j), CURVE_POINTS)).astype(int))
    curves = {"horizons_s": list(horizons), "position_rmse": [float(v) for v in pos],
              "speed_rmse": [float(v) for v in spd],
              "mistakes_so_far": {"t": (ages[keep] * dt).tolist(), "j": j[keep].tolist()},
              "realism_histograms": hist}
    return m, curves


def evaluate_policy(agent: Agent, scenario: envs.Scenario, *, split: str, episodes: int,
                    seed: int, horizons: tuple[float, ...] = DEFAULT_HORIZONS
                    ) -> dict[str, Any]:
    """Metrics and curves of ``agent`` on one split: ``episodes`` episodes seeded by ``seed``."""
    start = time.perf_counter()
    env = envs.make(scenario, split=split, seed=seed)
    space = env.action_space(env.possible_agents[0])
    observed = env.observation_space(env.possible_agents[0])
    try:
        if space != agent.action_space and agent.modules():
            raise EvaluationError(f"policy acts in {agent.action_space}, scenario "
                                  f"{scenario.name} in {space}")
        if (agent.modules() and agent.observation_space is not None
                and observed.shape != agent.observation_space.shape):
            raise EvaluationError(f"policy observes {agent.observation_space.shape[0]} values, "
                                  f"scenario {scenario.name} gives {observed.shape[0]}")
        pair = paired_rollouts(env, agent, episodes=episodes, seed=seed)
    finally:
        env.close()
    values, curves = split_metrics(pair, horizons=horizons, seed=seed)
    return {"split": split, "seed": seed, "episodes": episodes, "metrics": values,
            "curves": curves, "wall_seconds": time.perf_counter() - start}
