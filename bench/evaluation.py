"""Closed-loop evaluation of a policy on one scenario split: the paired rollouts every metric
reads, and the metrics of one run (docs/architecture.md#metrics-and-the-theory-they-stand-on).

For each seeded episode the learner drives with the expert labelling every state it visits, and
the expert drives from the same initial state with the learner asked what it would do at each of
its states. Vehicles are paired across the two rollouts by (episode, agent id), and trajectories
are aligned by age (steps since the vehicle appeared), so a learner trajectory is compared with
the expert's from the same start. Everything except the action agreement is computed from the
uniform kinematic records, so the numbers mean the same on highway-env and SUMO.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from roadmimic import envs
from roadmimic.agents.api import Agent
from roadmimic.agents.data.rollout import Rollouts, collect
from roadmimic.agents.spaces import actions_agree
from roadmimic.bench import metrics

# [m/s²] the hard-brake threshold (docs/architecture.md#metrics-and-the-theory-they-stand-on)
HARD_BRAKE = -3.0
GAP_CAP = 150.0  # [m] "no leader" and far leaders look alike to the occupancy features
HEADWAY_CAP = 10.0  # [s]
CURVE_POINTS = 60  # J(t) is stored at most at this many ages, for the board's plots
DEFAULT_HORIZONS = (1.0, 2.0, 4.0, 8.0)  # [s]


class EvaluationError(ValueError):
    """The policy cannot be evaluated on this scenario (e.g. another action space)."""


@dataclasses.dataclass
class PairedRollouts:
    learner: Rollouts  # learner drives; labels = the expert's action at each of its states
    expert: Rollouts  # expert drives from the same seeds
    predicted: np.ndarray  # the learner's action at each expert row
    policy_step: float  # [s] per env step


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
                          float(env.cfg["timing"]["policy_step"]))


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


FAILURES = ("collision", "off_road")


def mistakes_by_trajectory(roll: Rollouts, space: Any) -> list[np.ndarray]:
    """Per trajectory, expert disagreement by age. Failure is absorbing, as in Ross & Bagnell's
    cost: a vehicle that crashed or left the road counts a mistake at every later age up to the
    rollout's longest trajectory — removing it instead would leave only the survivors at late
    ages and bend J(t) down for exactly the policies that compound worst."""
    wrong = ~actions_agree(roll.transitions.actions, roll.labels, space)
    by_traj: dict[int, list[bool]] = {}
    for k, w in zip(roll.transitions.traj, wrong):
        by_traj.setdefault(int(k), []).append(bool(w))
    longest = max(len(v) for v in by_traj.values())
    return [np.asarray(v + [True] * (longest - len(v)) if roll.ends[k] in FAILURES else v,
                       dtype=float) for k, v in by_traj.items()]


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


def split_metrics(pair: PairedRollouts, space: Any, *,
                  horizons: tuple[float, ...] = DEFAULT_HORIZONS, seed: int = 0
                  ) -> tuple[dict[str, float], dict[str, Any]]:
    """(flat metrics, curves for plots) of one split's paired rollouts."""
    learner, expert, dt = pair.learner, pair.expert, pair.policy_step
    m: dict[str, float] = {}

    # Covariate shift: expert disagreement on the learner's own states vs on the expert's.
    on = 1.0 - float(actions_agree(learner.transitions.actions, learner.labels, space).mean())
    off = 1.0 - float(actions_agree(pair.predicted, expert.transitions.actions, space).mean())
    m.update(error_on_policy=on, error_expert_states=off,
             agreement_on_policy=1.0 - on, agreement_expert_states=1.0 - off,
             # add-0.01 smoothing keeps the ratio finite for a learner perfect on expert states
             shift_ratio=(on + 0.01) / (off + 0.01))

    # Compounding error: paired trajectories from the same initial state, aligned by age.
    lt, et = _tracks(learner), _tracks(expert)
    keys = [k for k in lt if k in et]
    steps = [max(int(round(h / dt)) - 1, 0) for h in horizons]
    pos = metrics.horizon_rmse([np.stack([lt[k]["x"], lt[k]["y"]], 1) for k in keys],
                               [np.stack([et[k]["x"], et[k]["y"]], 1) for k in keys], steps)
    spd = metrics.horizon_rmse([lt[k]["speed"] for k in keys], [et[k]["speed"] for k in keys],
                               steps)
    for h, p, s in zip(horizons, pos, spd):
        m[f"position_rmse_{h:g}s"] = float(p)
        m[f"speed_rmse_{h:g}s"] = float(s)
    j = metrics.mistakes_so_far(mistakes_by_trajectory(learner, space))
    ages = np.arange(1, len(j) + 1)
    alpha, r2 = metrics.fit_power_law(ages, j)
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
    try:
        if space != agent.action_space and agent.modules():
            raise EvaluationError(f"policy acts in {agent.action_space}, scenario "
                                  f"{scenario.name} in {space}")
        pair = paired_rollouts(env, agent, episodes=episodes, seed=seed)
    finally:
        env.close()
    values, curves = split_metrics(pair, space, horizons=horizons, seed=seed)
    return {"split": split, "seed": seed, "episodes": episodes, "metrics": values,
            "curves": curves, "wall_seconds": time.perf_counter() - start}
