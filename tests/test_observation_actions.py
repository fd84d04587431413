"""The shared layers: ego-frame observations and the action <-> command translation."""

from __future__ import annotations

import numpy as np
import pytest

from roadmimic.envs.actions import ActionCodec
from roadmimic.envs.observation import ObservationBuilder, Snapshot

OBS_CFG = {"neighbours": 2, "radius": 50.0, "ego_features": ["speed", "lane_offset", "left_lane"],
           "neighbour_features": ["present", "dx", "dy", "dvx"], "distance_scale": 10.0,
           "speed_scale": 10.0}


def record(x, y, heading, speed, lane_offset=0.0):
    return {"x": x, "y": y, "heading": heading, "speed": speed, "accel": 0.0, "lane_index": 0,
            "lane_offset": lane_offset, "length": 5.0, "width": 2.0, "leader_id": "",
            "gap": float("inf"), "collided": False, "off_road": False}


def snapshot(rows, visible=None):
    ids = [r[0] for r in rows]
    return Snapshot(
        ids=ids, xy=np.array([[r[1], r[2]] for r in rows], float),
        heading=np.array([r[3] for r in rows], float), speed=np.array([r[4] for r in rows], float),
        visible=np.array(visible if visible is not None else [True] * len(rows)),
        records={r[0]: record(*r[1:]) for r in rows},
        lane_heading={r[0]: 0.0 for r in rows}, side_lanes={r[0]: (True, False) for r in rows})


def test_neighbours_in_ego_frame_nearest_first():
    builder = ObservationBuilder(OBS_CFG, (-6.0, 3.0))
    # ego drives north (heading pi/2): a car 10 m north is 10 m ahead; one 5 m west is 5 m left.
    snap = snapshot([("ego", 0, 0, np.pi / 2, 10), ("ahead", 0, 10, np.pi / 2, 15),
                     ("left", -5, 0, np.pi / 2, 10), ("far", 0, 100, np.pi / 2, 10)])
    obs = builder.build(snap, ["ego"])[0]
    assert obs.shape == builder.space.shape and builder.space.contains(obs)
    np.testing.assert_allclose(obs[:3], [1.0, 0.0, 1.0], atol=1e-6)
    first, second = obs[3:7], obs[7:11]
    np.testing.assert_allclose(first, [1, 0, 0.5, 0], atol=1e-6)  # "left": 5 m to the left
    np.testing.assert_allclose(second, [1, 1.0, 0, 0.5], atol=1e-6)  # "ahead": +5 m/s faster


def test_absent_and_invisible_vehicles_leave_zero_slots():
    builder = ObservationBuilder(OBS_CFG, (-6.0, 3.0))
    snap = snapshot([("ego", 0, 0, 0, 10), ("gone", 5, 0, 0, 10), ("far", 60, 0, 0, 10)],
                    visible=[True, False, True])
    obs = builder.build(snap, ["ego"])[0]
    np.testing.assert_array_equal(obs[3:], np.zeros(8, np.float32))


def test_observation_is_clipped_to_its_box():
    builder = ObservationBuilder(OBS_CFG, (-6.0, 3.0))
    snap = snapshot([("ego", 0, 0, 0, 500)])
    assert builder.space.contains(builder.build(snap, ["ego"])[0])


def test_accel_lane_codec_round_trip_and_quantisation():
    codec = ActionCodec({"mode": "accel_lane", "accel_bins": 10, "accel_range": [-6.0, 3.0]})
    assert codec.space.nvec.tolist() == [10, 3]
    for bin_ in range(10):
        for lane in range(3):
            action = np.array([bin_, lane])
            assert (codec.encode(codec.decode(action)) == action).all()
    assert codec.decode(codec.encode((0.4, 0.0))) == (0.0, 0.0)  # nearest bin
    assert codec.decode(codec.encode((-100.0, 1.0))) == (-6.0, 1.0)  # clipped, left
    assert codec.decode(codec.constant_velocity()) == (0.0, 0.0)
    with pytest.raises(ValueError, match="not in"):
        codec.decode(np.array([10, 0]))


def test_accel_steer_codec_round_trip():
    codec = ActionCodec({"mode": "accel_steer", "accel_range": [-6.0, 3.0], "steer_max": 0.3})
    accel, steer = codec.decode(codec.encode((1.5, -0.1)))
    assert abs(accel - 1.5) < 1e-6 and abs(steer + 0.1) < 1e-6
    assert codec.space.contains(codec.encode((50.0, 9.0)))
