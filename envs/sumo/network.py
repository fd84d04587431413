"""SUMO networks built from a scenario's ``road`` section, cached by content hash.

``ring`` and ``onramp`` are plain node/edge(/connection) XML files turned into a ``.net.xml`` by
``netconvert``; ``grid`` is ``netgenerate --grid`` with every interior junction signalised;
``net`` is the user's own ``.net.xml`` (``road.net_file``, checked and hashed by
``envs.scenario``), used as it is. The
result lives in ``$ROADMIMIC_CACHE/sumo`` (default ``~/.cache/roadmimic/sumo/``) under
``sha256(road config + SUMO version)``; it is built in a temporary directory and renamed into place
atomically, so parallel test processes never see a half-written network.

Frame: ``--offset.disable-normalization`` keeps our coordinates, so x runs along the road at its
start and y points left (right-handed), as ``envs.records`` requires.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import sumo

from roadmimic.core import outputs, userinput
from roadmimic.core.userinput import InputError, Problem
from roadmimic.envs.records import LANE_WIDTH
from roadmimic.envs.sumo.schema import MAX_NET_BYTES

SUMO_HOME = Path(sumo.SUMO_HOME)
NETWORK_FORMAT = 2  # bump when the generated network changes for the same road config
YELLOW, ALL_RED, MIN_GREEN = 3, 2, 5  # [s] grid signal timing
# Attributes that name things (ids, lane lists, vehicle classes, free text): every other
# attribute holds numbers, flags or signal states, and none may be a non-finite number.
NAME_ATTRIBUTES = frozenset({
    "id", "from", "to", "via", "edges", "incLanes", "intLanes", "tl", "programID", "name",
    "type", "allow", "disallow", "bidi", "lanes", "origId", "key", "value", "fringe",
    "projParameter",
})
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?|(?i:[+-]?(?:nan|inf(?:inity)?))")


def _not_finite(value: str) -> bool:
    """Whether a value (a number, or a list of them: a shape) holds a number that is not
    finite: ``nan``, ``inf``, or a literal too large for a double (``1e999``)."""
    return any(_NUMBER.fullmatch(token) and not math.isfinite(float(token))
               for token in re.split(r"[\s,]+", value.strip()) if token)


class NetworkError(InputError):
    """A user's network that SUMO must not be given; names the file and ``road.net_file``."""


def sumo_version() -> str:
    """The SUMO release building the networks (part of the cache key)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("eclipse-sumo")
    except PackageNotFoundError:  # a SUMO installed outside pip: ask the binary
        out = subprocess.run([sumo_binary("netconvert"), "--version"], capture_output=True,
                             text=True).stdout
        return out.splitlines()[0] if out else "unknown"


def sumo_binary(name: str) -> str:
    return str(SUMO_HOME / "bin" / name)


def cache_root() -> Path:
    """``$ROADMIMIC_CACHE/sumo`` (the variable names roadmimic's cache root), else
    ``~/.cache/roadmimic/sumo``."""
    return Path(os.environ.get("ROADMIMIC_CACHE", Path.home() / ".cache" / "roadmimic")) / "sumo"


@dataclass(frozen=True)
class Network:
    """A built network and what demand generation needs to know about it."""

    net_file: Path
    road: dict[str, Any]
    meta: dict[str, Any]  # routes / entry and exit edges, written by the builder


def network_key(road: dict[str, Any]) -> str:
    text = json.dumps({"road": road, "sumo": sumo_version(), "format": NETWORK_FORMAT},
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def build_network(road: dict[str, Any]) -> Network:
    """The network for ``road`` (a resolved ``road`` section), building it only if not cached."""
    key = network_key(road)
    final = cache_root() / key
    if not (final / "net.net.xml").exists():
        final.parent.mkdir(parents=True, exist_ok=True)
        outputs.sweep(final.parent, key)  # what a killed build left
        tmp = outputs.temporary_name(final)
        outputs.remove(tmp)
        tmp.mkdir()
        try:
            meta = _BUILDERS[road["type"]](road, tmp)
            meta["edge_lengths"] = _edge_lengths(tmp / "net.net.xml")
            (tmp / "meta.json").write_text(json.dumps(meta, sort_keys=True))
            try:
                os.rename(tmp, final)  # atomic; another process may have won the race
            except OSError:
                if not (final / "net.net.xml").exists():
                    raise
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    meta = json.loads((final / "meta.json").read_text())
    return Network(net_file=final / "net.net.xml", road=dict(road), meta=meta)


def _edge_lengths(net_file: Path) -> dict[str, float]:
    """Length of lane 0 of every normal edge (what ``departPos`` is measured along)."""
    return edge_lengths(ElementTree.parse(net_file).getroot(), net_file)


def edge_lengths(root: ElementTree.Element, where: str | Path) -> dict[str, float]:
    """``_edge_lengths`` of a parsed network; a normal edge without a lane or a finite,
    non-negative length is refused (``NetworkError``)."""
    lengths = {}
    for edge in root.iter("edge"):
        if edge.get("function") in (None, "normal"):
            lane = edge.find("lane")
            text = lane.get("length") if lane is not None else None
            try:
                length = float(text)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                length = math.nan
            if not (math.isfinite(length) and length >= 0):
                raise NetworkError(Problem(
                    f"edge {edge.get('id')!r}: its first lane's length {text!r} is not a "
                    "finite number >= 0", "road.net_file", str(where)))
            lengths[edge.get("id")] = length
    return lengths


def check_net(data: bytes, where: str | Path) -> ElementTree.Element:
    """A user's network (``data``) parsed, once it is known safe to hand to SUMO: at most
    ``userinput.MAX_XML_DEPTH`` levels and ``MAX_XML_ELEMENTS`` elements (SUMO's parser dies
    of a deep file without a word), no DTD, a ``<net>`` root, and finite numbers in every
    numeric attribute (a ``nan`` length reaches the demand's arithmetic). Else one
    ``NetworkError`` line naming the file."""
    def refuse(what: str) -> NetworkError:
        return NetworkError(Problem(what, "road.net_file", str(where)))

    problem = userinput.xml_problem(data)
    if problem:
        raise refuse(problem)
    root = ElementTree.fromstring(data)
    if root.tag != "net":
        raise refuse(f"not a SUMO network (its root is <{root.tag}>, expected <net>)")
    for element in root.iter():
        if element.tag == "param":  # free key and value
            continue
        for attribute, value in element.attrib.items():
            if attribute not in NAME_ATTRIBUTES and _not_finite(value):
                raise refuse(f"<{element.tag} id={element.get('id')!r}> {attribute}="
                             f"{value[:40]!r}: not a finite number")
    edge_lengths(root, where)
    return root


def _run(args: list[str], cwd: Path) -> None:
    env = {**os.environ, "SUMO_HOME": str(SUMO_HOME)}
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{Path(args[0]).name} failed ({proc.returncode}):\n{proc.stderr}")


def _shape(points: list[tuple[float, float]]) -> str:
    return " ".join(f"{x:.3f},{y:.3f}" for x, y in points)


_COMMON = ["--no-turnarounds", "--offset.disable-normalization", "--no-warnings",
           "--default.lanewidth", str(LANE_WIDTH)]


def _ring(road: dict[str, Any], out: Path) -> dict[str, Any]:
    """Two half-circle edges ``top`` (a->b) and ``bottom`` (b->a), counter-clockwise; the lanes are
    centred on the circle of circumference ``length`` (``spreadType="center"``)."""
    radius = road["length"] / (2 * math.pi)
    n = 32  # shape points per half circle

    def arc(a0: float) -> str:
        return _shape([(radius * math.cos(a0 + math.pi * i / n),
                        radius * math.sin(a0 + math.pi * i / n)) for i in range(n + 1)])

    (out / "ring.nod.xml").write_text(
        f'<nodes>\n  <node id="a" x="{radius:.3f}" y="0" type="priority"/>\n'
        f'  <node id="b" x="{-radius:.3f}" y="0" type="priority"/>\n</nodes>\n')
    lanes, speed = road["lanes"], road["speed_limit"]
    (out / "ring.edg.xml").write_text(
        "<edges>\n"
        f'  <edge id="top" from="a" to="b" numLanes="{lanes}" speed="{speed}" '
        f'spreadType="center" shape="{arc(0.0)}"/>\n'
        f'  <edge id="bottom" from="b" to="a" numLanes="{lanes}" speed="{speed}" '
        f'spreadType="center" shape="{arc(math.pi)}"/>\n</edges>\n')
    _run([sumo_binary("netconvert"), "-n", "ring.nod.xml", "-e", "ring.edg.xml",
          "-o", "net.net.xml", *_COMMON], out)
    return {"routes": {"top": ["top", "bottom"], "bottom": ["bottom", "top"]}}


def _onramp(road: dict[str, Any], out: Path) -> dict[str, Any]:
    """Freeway ``in -> merge -> out`` along +x (left road border on y = 0, lanes to the right) and a
    one-lane ``ramp`` joining from the right. On ``merge`` the ramp continues as the rightmost
    acceleration lane (lane 0), which has no successor: a lane drop that forces ramp vehicles left.
    """
    length, lanes, speed = road["length"], road["lanes"], road["speed_limit"]
    x1 = 0.4 * length  # merge start
    accel = min(250.0, 0.2 * length)  # acceleration lane length
    x2 = x1 + accel
    ramp_len = road["ramp_length"]
    angle = math.radians(8.0)
    y_ramp = -(lanes + 0.5) * LANE_WIDTH  # centre of the acceleration lane
    ramp_start = (x1 - ramp_len * math.cos(angle), y_ramp - ramp_len * math.sin(angle))
    (out / "onramp.nod.xml").write_text(
        "<nodes>\n"
        '  <node id="start" x="0" y="0" type="priority"/>\n'
        f'  <node id="merge" x="{x1:.3f}" y="0" type="priority"/>\n'
        f'  <node id="drop" x="{x2:.3f}" y="0" type="priority"/>\n'
        f'  <node id="end" x="{length:.3f}" y="0" type="priority"/>\n'
        f'  <node id="ramp" x="{ramp_start[0]:.3f}" y="{ramp_start[1]:.3f}" type="priority"/>\n'
        "</nodes>\n")
    ramp_shape = _shape([ramp_start, (x1, y_ramp)])
    (out / "onramp.edg.xml").write_text(
        "<edges>\n"
        f'  <edge id="in" from="start" to="merge" numLanes="{lanes}" speed="{speed}"/>\n'
        f'  <edge id="merge" from="merge" to="drop" numLanes="{lanes + 1}" speed="{speed}"/>\n'
        f'  <edge id="out" from="drop" to="end" numLanes="{lanes}" speed="{speed}"/>\n'
        f'  <edge id="ramp" from="ramp" to="merge" numLanes="1" speed="{min(speed, 25.0)}" '
        f'spreadType="center" shape="{ramp_shape}"/>\n</edges>\n')
    cons = ['  <connection from="ramp" to="merge" fromLane="0" toLane="0"/>']
    for i in range(lanes):
        cons.append(f'  <connection from="in" to="merge" fromLane="{i}" toLane="{i + 1}"/>')
        cons.append(f'  <connection from="merge" to="out" fromLane="{i + 1}" toLane="{i}"/>')
    (out / "onramp.con.xml").write_text("<connections>\n" + "\n".join(cons) +
                                        "\n</connections>\n")
    _run([sumo_binary("netconvert"), "-n", "onramp.nod.xml", "-e", "onramp.edg.xml",
          "-x", "onramp.con.xml", "-o", "net.net.xml", *_COMMON], out)
    return {"routes": {"main": ["in", "merge", "out"], "ramp": ["ramp", "merge", "out"]},
            "main_lanes": lanes}


def _grid(road: dict[str, Any], out: Path) -> dict[str, Any]:
    """``netgenerate --grid`` of ``grid_size``^2 junctions with fringe edges attached; every
    interior junction gets a static signal with one green phase per approach
    (``--tls.layout incoming``), so no two conflicting streams ever have green together. The
    cycle is ``4 * (green + 3 s yellow + 2 s all-red)``, greens at least 5 s."""
    n, block = road["grid_size"], road["block_length"]
    # four phases of green + yellow + all-red make one cycle; netgenerate's --tls.cycle.time
    # silently falls back to 31 s greens when the cycle is too short, so set greens directly
    green = max(MIN_GREEN, int(round(road["signal_cycle"] / 4 - YELLOW - ALL_RED)))
    letters = [chr(ord("A") + i) for i in range(n)]
    interior = [f"{c}{j}" for c in letters for j in range(n)]
    _run([sumo_binary("netgenerate"), "--grid", "--grid.number", str(n),
          "--grid.length", str(block), "--grid.attach-length", str(block),
          "--default.lanenumber", str(road["lanes"]), "--default.speed", str(road["speed_limit"]),
          "--tls.set", ",".join(interior), "--tls.layout", "incoming",
          "--tls.green.time", str(green), "--tls.yellow.time", str(YELLOW),
          "--tls.allred.time", str(ALL_RED),
          "-o", "net.net.xml", *_COMMON], out)
    fringe = ([f"left{j}" for j in range(n)] + [f"right{j}" for j in range(n)]
              + [f"bottom{i}" for i in range(n)] + [f"top{i}" for i in range(n)])
    neighbour = {}
    for j in range(n):
        neighbour[f"left{j}"], neighbour[f"right{j}"] = f"A{j}", f"{letters[-1]}{j}"
    for i, c in enumerate(letters):
        neighbour[f"bottom{i}"], neighbour[f"top{i}"] = f"{c}0", f"{c}{n - 1}"
    entries = [f"{f}{neighbour[f]}" for f in fringe]
    exits = [f"{neighbour[f]}{f}" for f in fringe]
    return {"entries": entries, "exits": exits}


def _net(road: dict[str, Any], out: Path) -> dict[str, Any]:
    """The user's network, copied as it is (its frame is its own), refused if it changed since
    the scenario was loaded; its routes are the scenario's ``road.routes``."""
    data = userinput.read_bytes(road["net_path"], max_bytes=MAX_NET_BYTES, error=NetworkError)
    if hashlib.sha256(data).hexdigest() != road["net_sha256"]:
        raise NetworkError(Problem("changed since the scenario was loaded", "road.net_file",
                                   road["net_path"]))
    check_net(data, road["net_path"])
    (out / "net.net.xml").write_bytes(data)
    return {"routes": {name: list(r["edges"]) for name, r in road["routes"].items()}}


_BUILDERS = {"ring": _ring, "onramp": _onramp, "grid": _grid, "net": _net}
