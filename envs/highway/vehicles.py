"""Vehicles of the highway-env backend: agents that execute commands, and per-vehicle drivers.

Every vehicle is a highway-env ``IDMVehicle`` whose IDM/MOBIL class constants are shadowed by
instance attributes (``apply_driver``), so driver types differ per vehicle without touching the
class. Background vehicles decide by themselves (``BackgroundVehicle``); agents are
``CommandVehicle``s carrying the expert's parameters (the expert calls their ``acceleration()`` and
``mobil()``) whose ``act()`` executes the policy's command instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.graphics import VehicleGraphics
from highway_env.vehicle.kinematics import Vehicle

from roadmimic.envs.actions import Command


def apply_driver(vehicle: IDMVehicle, params: dict[str, Any]) -> None:
    """Give ``vehicle`` the driver ``params`` (a scenario DRIVER mapping) as instance attributes
    that shadow ``IDMVehicle``'s class constants. ``DISTANCE_WANTED`` includes the vehicle length,
    as highway-env's own default (``5.0 + ControlledVehicle.LENGTH``) does."""
    vehicle.target_speed = float(params["target_speed"])
    vehicle.TIME_WANTED = float(params["time_gap"])
    vehicle.DISTANCE_WANTED = float(params["min_gap"]) + vehicle.LENGTH
    vehicle.COMFORT_ACC_MAX = float(params["accel_max"])
    vehicle.COMFORT_ACC_MIN = -float(params["decel_comfort"])
    vehicle.DELTA = float(params["delta"])
    vehicle.POLITENESS = float(params["politeness"])
    vehicle.LANE_CHANGE_MIN_ACC_GAIN = float(params["lane_change_threshold"])


class RoadUser:
    """What every vehicle of ours adds to ``IDMVehicle``.

    - ``lane_distance_to`` measures along connected lanes. highway-env (>= 1.12, connected-lane
      neighbour search) finds leaders on the next lane segment, but ``RoadObject.lane_distance_to``
      projects them on the current lane, which on a roundabout's curved segments can give a tiny or
      negative gap and an IDM braking without end.
    - Speeds never become negative: a stock IDM vehicle told to yield (target speed 0 by
      ``RegulatedRoad``) or braking hard otherwise drives backwards (``Vehicle.MIN_SPEED = -40``).

    ``lane_coordinates`` is the one place our code asks for a vehicle's coordinates on a lane (the
    fast engine answers it from memory).
    """

    def lane_coordinates(self, lane: Any) -> tuple[float, float]:
        """``lane.local_coordinates(self.position)``."""
        return lane.local_coordinates(self.position)

    @property
    def on_road(self) -> bool:
        """``RoadObject.on_road``, on ``lane_coordinates``."""
        lane = self.lane
        s, r = self.lane_coordinates(lane)
        return lane.on_lane(self.position, s, r)

    def lane_distance_to(self, other: Any, lane: Any = None) -> float:
        if not other:
            return np.nan
        mine, theirs = self.lane_index, getattr(other, "lane_index", None)
        if lane is None and theirs is not None and theirs[:2] != mine[:2]:
            s_self = self.lane_coordinates(self.lane)[0]
            s_other = other.lane.local_coordinates(other.position)[0]
            if theirs[0] == mine[1]:  # on a lane that follows ours
                return float(self.lane.length - s_self + s_other)
            if theirs[1] == mine[0]:  # on a lane that leads to ours
                return float(-(s_self + other.lane.length - s_other))
        return super().lane_distance_to(other, lane)

    def step(self, dt: float) -> None:
        super().step(dt)
        if self.speed < 0.0:
            self.speed = 0.0


class BackgroundVehicle(RoadUser, IDMVehicle):
    """A background driver: highway-env's IDM + MOBIL with ``RoadUser``'s two corrections."""


class ConstructionVehicle(IDMVehicle):
    """Background class for the throw-away scene highway-env builds when an env is constructed.

    ``IntersectionEnv._make_vehicles`` assigns IDM constants on its ``other_vehicles_type`` class;
    pointing it here keeps ``IDMVehicle`` itself untouched for everyone else in the process.
    """


class CommandVehicle(RoadUser, IDMVehicle):
    """An agent's vehicle: executes ``(acceleration, lateral)`` commands (``envs.actions``).

    ``accel_lane``: a lane change (+1 left, -1 right) retargets the lane once per policy step, as
    ``ControlledVehicle.act`` does for ``LANE_LEFT``/``LANE_RIGHT`` (impossible changes are
    ignored); every frame steers with ``steering_control(target_lane_index)``. ``accel_steer``: the
    steering angle is applied directly (our positive-left sign negated into highway-env's frame).
    In both modes the acceleration is clipped so that the speed never becomes negative.
    """

    clip = staticmethod(np.clip)  # the fast engine swaps in an equal scalar version

    desired_speed: float = 25.0
    is_yielding: bool = False  # set by highway-env's RegulatedRoad.enforce_road_rules

    def __init__(self, road, position, heading: float = 0, speed: float = 0, **kwargs: Any):
        super().__init__(road, position, heading, speed, **kwargs)
        self.enable_lane_change = False
        self.mode = "accel_lane"
        self.sim_step = 0.1
        self.hold = 0.1  # [s] the policy step: how long a command is held
        self.command: Command = (0.0, 0.0)
        self.roadmimic_id = ""

    @property
    def target_speed(self) -> float:
        """The driver's desired speed, or 0 while the road's priority rules make it yield."""
        return 0.0 if self.is_yielding else self.desired_speed

    @target_speed.setter
    def target_speed(self, value: float) -> None:
        # RegulatedRoad writes 0 to make a vehicle yield and the lane speed limit to release it;
        # ``is_yielding`` carries both, so the driver's own desired speed is kept instead.
        pass

    @property
    def color(self) -> tuple[int, int, int]:
        """Agents are drawn in highway-env's ego colour (red once crashed)."""
        return VehicleGraphics.RED if self.crashed else VehicleGraphics.EGO_COLOR

    @color.setter
    def color(self, value: Any) -> None:
        pass  # RegulatedRoad recolours yielding vehicles; agents keep theirs

    @color.deleter
    def color(self) -> None:
        pass

    def configure(self, params: dict[str, Any], mode: str, sim_step: float,
                  policy_step: float) -> None:
        apply_driver(self, params)
        self.desired_speed = float(params["target_speed"])
        self.mode = mode
        self.sim_step = sim_step
        self.hold = policy_step

    def set_command(self, command: Command) -> None:
        """The command for the coming policy step; a lane change takes effect now."""
        self.command = command
        if self.mode == "accel_lane" and command[1] != 0 and not self.crashed:
            _from, _to, _id = self.target_lane_index
            new_id = _id - int(np.sign(command[1]))  # highway-env lane ids grow to the right
            if 0 <= new_id < len(self.road.network.graph[_from][_to]):
                lane_index = (_from, _to, new_id)
                if self.road.network.get_lane(lane_index).is_reachable_from(self.position):
                    self.target_lane_index = lane_index

    def act(self, action: Any = None) -> None:
        if self.crashed:
            return  # Vehicle.clip_actions brakes a crashed vehicle to a stop
        accel, lateral = self.command
        if self.mode == "accel_steer":
            # Track the lane actually driven so that follow_road() keeps the route in step.
            if self.lane_index[:2] == self.target_lane_index[:2]:
                self.target_lane_index = self.lane_index
            self.follow_road()
            steering = -float(lateral)
        else:
            self.follow_road()
            steering = self.steering_control(self.target_lane_index)
        steering = float(self.clip(steering, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE))
        accel = max(float(accel), -self.speed / self.sim_step)
        Vehicle.act(self, {"steering": steering, "acceleration": accel})
