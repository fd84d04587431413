"""The uniform kinematic record: one per agent per step, same fields and SI units on both backends.

Frame: right-handed, x along the road at the start, y to the left, heading counter-clockwise [rad].
``lane_index`` counts from the rightmost lane (0), as SUMO does. ``gap`` is the bumper-to-bumper
distance to ``leader_id`` in the same lane ahead (``inf`` and ``""`` when there is none, so
records compare equal with ``==``). Metrics read only these fields, so their numbers mean the
same on highway-env and SUMO.
"""

from __future__ import annotations

from typing import TypedDict

LANE_WIDTH = 4.0  # [m] highway-env's StraightLane.DEFAULT_WIDTH and SUMO's default lane width
# What a vehicle's record can hold, (low, high): positions within 100 km of the origin (far past
# any road a scenario builds), speeds within 100 m/s (360 km/h), a size inside a 50 m by 10 m box.
# Outside them a record is no vehicle's: a dataset holding one is refused (data.datasets.check).
RECORD_RANGES: dict[str, tuple[float, float]] = {
    "x": (-100_000.0, 100_000.0), "y": (-100_000.0, 100_000.0), "speed": (-100.0, 100.0),
    "length": (0.0, 50.0), "width": (0.0, 10.0)}


class KinematicRecord(TypedDict):
    x: float
    y: float
    heading: float
    speed: float
    accel: float
    lane_index: int
    lane_offset: float
    length: float
    width: float
    leader_id: str
    gap: float
    collided: bool
    off_road: bool


KINEMATIC_FIELDS: tuple[str, ...] = tuple(KinematicRecord.__annotations__)
