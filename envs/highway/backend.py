"""The highway-env backend: one highway-env road, stepped as ``AbstractEnv._simulate`` does.

highway-env's env classes are only containers here: their road-making method builds the network
(``scenes``), while vehicles, stepping, terminations, observations and the expert are ours. We never
call ``env.step`` or use highway-env's action/observation types. Frames: highway-env draws with y
down (lane ids grow to the right, heading clockwise); records and snapshots are right-handed, so y
and headings are negated, lanes count from the right and lane offsets are positive to the left.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Obstacle

from roadmimic.envs.actions import Command
from roadmimic.envs.base import Backend
from roadmimic.envs.highway import features
from roadmimic.envs.highway.expert import expert_command, expert_decision
from roadmimic.envs.highway.scenes import SCENES, Scene
from roadmimic.envs.highway.vehicles import BackgroundVehicle, CommandVehicle, apply_driver
from roadmimic.envs.observation import Snapshot
from roadmimic.envs.records import KinematicRecord
from roadmimic.envs.scenario import OBSERVATION_OPTIONS, Scenario

_CONSTRUCTION = {  # the scene highway-env builds in its constructor: as small as it allows
    "other_vehicles_type": "roadmimic.envs.highway.vehicles.ConstructionVehicle",
    "vehicles_count": 0,
    "controlled_vehicles": 1,
    "initial_vehicle_count": 1,
    "offscreen_rendering": True,
}


_State = tuple[KinematicRecord, np.ndarray, float, float, tuple[bool, bool]]


def _wrapped(angle: float) -> float:
    """``observation.wrap_angle`` of one number, without numpy (Python's ``%`` rounds as
    numpy's ``remainder``)."""
    return (float(angle) + math.pi) % (2 * math.pi) - math.pi


class HighwayBackend(Backend):
    """A scenario split on highway-env (see module docstring).

    ``agent_class``, ``background_class`` and ``road_class`` (``None``: the scene's own,
    ``JoinedLanesRoad`` or ``PriorityRoad``) are class attributes so that a faster engine can be
    injected by subclassing, without patching highway-env.
    """

    agent_class: type[CommandVehicle] = CommandVehicle
    background_class: type[IDMVehicle] = BackgroundVehicle
    road_class: type[Road] | None = None

    def __init__(self, cfg: dict[str, Any], scenario: Scenario, render_mode: str | None = None):
        super().__init__(cfg, scenario)
        self.render_mode = render_mode
        timing = cfg["timing"]
        self.dt = float(timing["sim_step"])
        self.frames = int(round(timing["policy_step"] / timing["sim_step"]))
        self.mode = cfg["action"]["mode"]
        self.accel_range = (float(cfg["action"]["accel_range"][0]),
                            float(cfg["action"]["accel_range"][1]))
        scene_cls = SCENES[cfg["road"]["type"]]
        env = scene_cls.env_class(config={**_CONSTRUCTION,
                                          "simulation_frequency": int(round(1.0 / self.dt)),
                                          "policy_frequency": 1.0 / timing["policy_step"]},
                                  render_mode=render_mode)
        self.env = env
        self.scene: Scene = scene_cls(cfg, env)
        self.road: Road = env.road
        self.viewer = None
        self._agents: list[CommandVehicle] = []  # controlled now, in creation order
        self._by_id: dict[str, Vehicle] = {}
        self._ended: dict[str, _State] = {}  # last-known state of agents that just ended
        self.observation_options = [o for o in OBSERVATION_OPTIONS if cfg["observation"].get(o)]

    # --- episode ------------------------------------------------------------------------------

    def reset(self, seed: int) -> None:
        """A fresh road and vehicles, all randomness from ``seed``.

        The env's generator (also ``road.np_random``: lane choices, positions, routes) is reseeded;
        background driver types are drawn by ``share`` from a separate generator on the same seed.
        """
        self.env.np_random = np.random.default_rng(seed)
        road = self.scene.build_road(self.road_class or self.scene.road_class)
        self.env.road = self.road = road
        agents, background = self.scene.populate(
            road, int(self.cfg["controlled"]["count"]), int(self.cfg["traffic"]["vehicles"]),
            self.agent_class, self.background_class)
        drivers = self.cfg["traffic"]["drivers"]
        shares = np.array([d["share"] for d in drivers], dtype=float)
        types = np.random.default_rng(seed).choice(len(drivers), size=len(background),
                                                   p=shares / shares.sum())
        self._by_id = {}
        for i, (v, t) in enumerate(zip(background, types)):
            apply_driver(v, drivers[t]["params"])
            self._name(v, f"bg{i}")
        for i, obj in enumerate(road.objects):
            self._name(obj, f"obstacle{i}")
        for i, agent in enumerate(agents):
            agent.configure(self.cfg["expert"], self.mode, self.dt,
                            float(self.cfg["timing"]["policy_step"]))
            self._name(agent, f"ego{i}")
        self._agents = list(agents)
        self._ended = {}
        self.env.controlled_vehicles = list(agents)

    def _name(self, obj: Any, name: str) -> None:
        obj.roadmimic_id = name
        self._by_id[name] = obj

    def controlled(self) -> list[str]:
        return [v.roadmimic_id for v in self._agents]

    def step(self, commands: dict[str, Command]) -> dict[str, str]:
        """Apply the commands, run ``policy_step / sim_step`` frames of ``road.act(); road.step``
        (``AbstractEnv._simulate``), then end agents that crashed, arrived or left the road.
        Crashed agents stay on the road as obstacles; arrived and off-road ones are removed, and so
        are background vehicles leaving the map (``Scene.leaving``)."""
        for sid, command in commands.items():
            self._by_id[sid].set_command(command)
        road = self.road
        road.simulate(self.frames, self.dt)
        ended: dict[str, str] = {}
        self._ended = {}
        gone: list[Vehicle] = []
        for v in self._agents:
            if v.crashed:
                reason = "collision"
            elif self.scene.arrived(v):
                reason = "arrived"
            elif not v.on_road:
                reason = "off_road"
            else:
                continue
            ended[v.roadmimic_id] = reason
            self._ended[v.roadmimic_id] = self._state(v)
            if reason != "collision":  # crashed vehicles stay on the road as obstacles
                gone.append(v)
        if ended:
            self._agents = [v for v in self._agents if v.roadmimic_id not in ended]
        road.vehicles = [v for v in road.vehicles if not (
            v in gone or (not isinstance(v, CommandVehicle) and self.scene.leaving(v)))]
        if self._agents:
            self.env.controlled_vehicles = list(self._agents)
        return ended

    # --- state --------------------------------------------------------------------------------

    def _state(self, v: Vehicle) -> _State:
        """Record, position and heading (our frame), lane heading and side lanes, now."""
        network = self.road.network
        lane_index = v.lane_index
        lane = v.lane
        s, lateral = v.lane_coordinates(lane)
        n_lanes = len(network.graph[lane_index[0]][lane_index[1]])
        front, _ = self.road.neighbour_vehicles(v, lane_index)
        if front is None:
            leader, gap = "", math.inf
        else:  # IDMVehicle.acceleration's distance, minus half of each length
            leader = getattr(front, "roadmimic_id", "")
            gap = float(v.lane_distance_to(front) - (v.LENGTH + front.LENGTH) / 2)
        heading = _wrapped(-v.heading)
        record = KinematicRecord(
            x=float(v.position[0]), y=-float(v.position[1]), heading=heading,
            speed=float(v.speed), accel=float(v.action["acceleration"]),
            lane_index=int(n_lanes - 1 - lane_index[2]), lane_offset=-float(lateral),
            length=float(v.LENGTH), width=float(v.WIDTH), leader_id=leader, gap=gap,
            collided=bool(v.crashed), off_road=not v.on_road)
        lane_heading = _wrapped(-lane.heading_at(s))
        side = (lane_index[2] > 0, lane_index[2] < n_lanes - 1)
        return record, np.array([record["x"], record["y"]]), heading, lane_heading, side

    def snapshot(self, ended: tuple[str, ...] = ()) -> Snapshot:
        """Every vehicle and solid obstacle on the road, plus last-known rows for ``ended`` agents
        that have left it; records for the agents and for ``ended``."""
        objects = self.road.vehicles + [o for o in self.road.objects if isinstance(o, Obstacle)]
        ids = [o.roadmimic_id for o in objects]
        n = len(objects)
        xy = np.empty((n, 2))
        heading = np.empty(n)
        speed = np.empty(n)
        for i, o in enumerate(objects):
            xy[i, 0], xy[i, 1] = o.position[0], -o.position[1]
            heading[i], speed[i] = -o.heading, o.speed
        visible = np.ones(n, dtype=bool)
        snap = Snapshot(ids=ids, xy=xy, heading=heading, speed=speed, visible=visible)
        for v in self._agents:
            record, _, _, lane_heading, side = self._state(v)
            snap.records[v.roadmimic_id] = record
            snap.lane_heading[v.roadmimic_id] = lane_heading
            snap.side_lanes[v.roadmimic_id] = side
        if self.observation_options:  # opt-in blocks only when a scenario asks for them
            snap.extras = features.extras(self._agents, self.observation_options)
        extra = []
        for sid in ended:
            record, pos, head, lane_heading, side = self._ended[sid]
            snap.records[sid] = record
            snap.lane_heading[sid] = lane_heading
            snap.side_lanes[sid] = side
            if sid not in ids:
                extra.append((sid, pos, head, record["speed"]))
        if extra:
            snap.ids = ids + [e[0] for e in extra]
            snap.xy = np.vstack([xy, [e[1] for e in extra]])
            snap.heading = np.concatenate([heading, [e[2] for e in extra]])
            snap.speed = np.concatenate([speed, [e[3] for e in extra]])
            snap.visible = np.concatenate([visible, np.zeros(len(extra), dtype=bool)])
        return snap

    def expert_commands(self, ids: list[str]) -> dict[str, Command]:
        """IDM + MOBIL on the current state, read-only (``envs.highway.expert``)."""
        return {sid: expert_command(self._by_id[sid], self.accel_range) for sid in ids}

    def expert_rules(self, ids: list[str]) -> dict[str, tuple[str, str]]:
        """The rules behind ``expert_commands`` (``envs.highway.expert.RULES``)."""
        return {sid: expert_decision(self._by_id[sid], self.accel_range)[1] for sid in ids}

    # --- rendering ----------------------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        """An RGB frame from highway-env's ``EnvViewer``, centred on the first agent."""
        if self.render_mode != "rgb_array":
            return None
        if self.viewer is None:
            os.environ["SDL_VIDEODRIVER"] = "dummy"  # no display: draw on an offscreen surface
            from highway_env.envs.common.graphics import EnvViewer

            self.viewer = EnvViewer(self.env)
            self.viewer.enabled = True  # EnvViewer disables drawing under the dummy driver
            self.env.viewer = self.viewer
        self.viewer.display()
        return self.viewer.get_image()

    def close(self) -> None:
        if self.viewer is not None:
            self.viewer.close()
            self.viewer = None
            self.env.viewer = None


def raw_benchmark(cfg: dict[str, Any], scenario: Scenario, steps: int, seed: int) -> dict:
    """The bare simulator's speed on the same scene, with the configured ``engine``: the backend's
    road and vehicles after ``reset(seed)``, agents replaced by the engine's IDM drivers with the
    expert's parameters (``IDMVehicle.create_from``), then ``steps`` policy steps of
    ``road.simulate``. No observations, experts or records; agent-steps = agents x policy steps."""
    from roadmimic.envs.highway import backend_class

    backend = backend_class(cfg)(cfg, scenario)
    backend.reset(seed)
    road = backend.road
    n_agents = 0
    for i, v in enumerate(road.vehicles):
        if isinstance(v, CommandVehicle):
            idm = backend.background_class.create_from(v)
            apply_driver(idm, cfg["expert"])
            road.vehicles[i] = idm
            n_agents += 1
    road.simulate(backend.frames, backend.dt)  # untimed: the first frame loads compiled code
    start = time.perf_counter()
    road.simulate(steps * backend.frames, backend.dt)
    seconds = time.perf_counter() - start
    backend.close()
    return {"agent_steps": n_agents * steps, "seconds": seconds}
