"""Top-down RGB frames of a SUMO network and its vehicles (matplotlib, Agg; no SUMO GUI)."""

from __future__ import annotations

import math
from typing import Any
from xml.etree import ElementTree

import matplotlib

matplotlib.use("Agg")
import libsumo  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from roadmimic.envs.records import LANE_WIDTH  # noqa: E402
from roadmimic.envs.sumo.demand import Demand, vehicle_size  # noqa: E402
from roadmimic.envs.sumo.network import Network  # noqa: E402

AGENT_COLOUR, BACKGROUND_COLOUR = "#d62728", "#1f77b4"


class Renderer:
    """Draws lanes once (from the ``.net.xml`` lane shapes) and vehicles per frame."""

    def __init__(self, net: Network, size_px: int = 600):
        lanes = []
        for lane in ElementTree.parse(net.net_file).getroot().iter("lane"):
            pts = [tuple(map(float, p.split(","))) for p in lane.get("shape").split()]
            lanes.append(pts)
        allpts = np.concatenate([np.asarray(p) for p in lanes])
        lo, hi = allpts.min(axis=0) - 10, allpts.max(axis=0) + 10
        span = hi - lo
        aspect = span[1] / span[0]
        self.fig = plt.figure(figsize=(6, max(1.5, 6 * aspect)), dpi=size_px / 6)
        self.ax = self.fig.add_axes((0, 0, 1, 1))
        self.ax.set_xlim(lo[0], hi[0])
        self.ax.set_ylim(lo[1], hi[1])
        self.ax.set_aspect("equal")
        self.ax.axis("off")
        self.ax.set_facecolor("#e8e8e8")
        self.fig.patch.set_facecolor("#e8e8e8")
        # lane width in points so roads look as wide as they are
        px_per_m = self.fig.get_figwidth() * self.fig.dpi / span[0]
        width_pt = LANE_WIDTH * px_per_m * 72 / self.fig.dpi
        self.ax.add_collection(LineCollection(lanes, colors="#555555", linewidths=width_pt,
                                              capstyle="butt"))
        self.ax.add_collection(LineCollection(lanes, colors="#888888", linewidths=0.3))
        self.cars = PolyCollection([], zorder=3, linewidths=1.5)
        self.ax.add_collection(self.cars)
        self.ax.legend(handles=[Patch(color=AGENT_COLOUR, label="agent (controlled)"),
                                Patch(color=BACKGROUND_COLOUR, label="background (SUMO)")],
                       loc="upper right", fontsize=8, framealpha=0.85)

    def draw(self, results: dict[str, dict[int, Any]], agents: set[str],
             demand: Demand | None = None) -> np.ndarray:
        polys, colours = [], []
        for vid, r in results.items():
            fx, fy = r[libsumo.VAR_POSITION]
            h = math.radians(90.0 - r[libsumo.VAR_ANGLE])
            c, s = math.cos(h), math.sin(h)
            length, width = demand.size_of(vid) if demand is not None else vehicle_size({})
            # rectangle from the front bumper backwards
            corners = [(0, width / 2), (0, -width / 2), (-length, -width / 2),
                       (-length, width / 2)]
            polys.append([(fx + c * dx - s * dy, fy + s * dx + c * dy) for dx, dy in corners])
            colours.append(AGENT_COLOUR if vid in agents else BACKGROUND_COLOUR)
        self.cars.set_verts(polys)
        self.cars.set_facecolors(colours)
        self.cars.set_edgecolors(colours)  # keeps small cars visible on large maps
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        plt.close(self.fig)
