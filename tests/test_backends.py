"""The backend registry (``envs.backends``) and the scenario file's hostile cases.

Each simulator owns its piece of the scenario schema and registers itself; the scenario schema is
the common part plus every registered piece. The built-in scenarios must resolve and hash exactly
as they did before the schema was split (datasets and RunResults record the hash).
"""

from __future__ import annotations

import hashlib
import json

from roadmimic import envs

# Computed on main before the schema was split by backend: Scenario.hash; per split, the resolved
# configuration (key order included) and what `scenarios show` prints; the hash with each of the
# backend's opt-in observation blocks switched on.
PINNED = {
    "grid": ("72b9e514e565e6b0",
             {"train": "8c6be18e041fe8ef", "rush": "473b27f8569492f1",
              "short_cycle": "d813187de054fbe2"},
             {"train": "9e42bb27314f2533", "rush": "366b0f362d026b56",
              "short_cycle": "e231c830935408aa"},
             {"lane_neighbours": "9324a8de29a59a26", "lane_end": "5f51fa3b14185124",
              "route": "72b9e514e565e6b0", "signals": "72b9e514e565e6b0"}),
    "highway": ("39ab6ea3f08b7a84",
                {"train": "ad300a1f81c493c3", "dense": "97efd0df8b428a89",
                 "aggressive": "d0d0697b96e262c2", "long": "30ad681ef5903b26"},
                {"train": "ad300a1f81c493c3", "dense": "97efd0df8b428a89",
                 "aggressive": "d0d0697b96e262c2", "long": "30ad681ef5903b26"},
                {"lane_neighbours": "39ab6ea3f08b7a84", "lane_end": "0c88cd6a9e3fe98b",
                 "route": "0f85e838414d45b4", "junction": "0865ee0c91aefaa0",
                 "target_lane": "edf65541d71a5065"}),
    "intersection": ("f026f283e4fb2d58",
                     {"train": "0ccec11d17d67e52", "busy": "a00a472ce16b169e",
                      "bold": "f8e2bfaaab0da89b"},
                     {"train": "02c9d11b49d13eb4", "busy": "3dd07d891d2f8cfb",
                      "bold": "b2ec77d9785f74e7"},
                     {"lane_neighbours": "f026f283e4fb2d58", "lane_end": "138b0128723abbfe",
                      "route": "f026f283e4fb2d58", "junction": "f026f283e4fb2d58",
                      "target_lane": "02a540acfc1ea593"}),
    "merge": ("30c18d719d901846",
              {"train": "4b1ef18ffa2007e7", "dense": "5f8af6a14f993eb1",
               "polite": "38365fecaec98f1f"},
              {"train": "6541077321d8ecf3", "dense": "1a4c70bbc4757d41",
               "polite": "14adf31e3b72f673"},
              {"lane_neighbours": "fd7081c90427ed53", "lane_end": "9dbece13d52293be",
               "route": "644cebc16d75c0e1", "junction": "24812f306e05d6a6",
               "target_lane": "130f6ad5067f39cd"}),
    "onramp": ("a7ea68662735ff2d",
               {"train": "8a1df4e3e2457fd5", "rush": "cfe99fd7103e0882",
                "trucks": "89c8fed57b61fc9e"},
               {"train": "4cd49633f4512cf1", "rush": "24cc21296f1cabf6",
                "trucks": "d8edd0cb972c164f"},
               {"lane_neighbours": "a7ea68662735ff2d", "lane_end": "45738589ef4b45c2",
                "route": "231f5cf9bf81ee45", "signals": "01bf7371abd777aa"}),
    "ring": ("80033082a3c2265f",
             {"train": "1652dbb8f2ecb355", "crowded": "f552d5fd7162bc17",
              "dawdlers": "4dbe912c8ea79c2d"},
             {"train": "144e9d1129088a68", "crowded": "17b1c6e4818aca9b",
              "dawdlers": "d9e738bd661de612"},
             {"lane_neighbours": "10bc488601c50a03", "lane_end": "0fee8c0888a75992",
              "route": "58007f880bdb12cd", "signals": "f7cf112f6e7e2cb7"}),
    "roundabout": ("42320e778dd1c81d",
                   {"train": "f2a749d15af77cc7", "busy": "8691ee79e036b391",
                    "long": "8102e2584a87b6b4"},
                   {"train": "0539ccffaaba06aa", "busy": "f8516e865718ab24",
                    "long": "58b2ae9866c78e56"},
                   {"lane_neighbours": "42320e778dd1c81d", "lane_end": "294cb5cb7b4e903f",
                    "route": "42320e778dd1c81d", "junction": "42320e778dd1c81d",
                    "target_lane": "42320e778dd1c81d"}),
}


def _fingerprint(value: object) -> str:
    return hashlib.sha256(json.dumps(value).encode()).hexdigest()[:16]


def test_builtin_scenarios_resolve_and_hash_as_before():
    scenarios = {s.name: s for s in envs.iter_scenarios()}
    assert set(scenarios) == set(PINNED)
    for name, (digest, configs, shown, options) in PINNED.items():
        scenario = scenarios[name]
        assert scenario.hash == digest, name
        assert {k: _fingerprint(v) for k, v in scenario.splits.items()} == configs, name
        assert {k: _fingerprint(envs.scenario.applicable(v))
                for k, v in scenario.splits.items()} == shown, name
        for option, value in options.items():
            assert envs.load_scenario(name, observation={option: True}).hash == value, (
                name, option)


def test_the_engine_is_not_part_of_the_hash():
    for name in ("highway", "merge", "roundabout", "intersection"):
        assert envs.load_scenario(name, engine="stock").hash == PINNED[name][0]


NET = """<net>
  <edge id="ab" from="a" to="b"><lane id="ab_0" index="0" speed="25" length="400"/></edge>
  <edge id="bc" from="b" to="c"><lane id="bc_0" index="0" speed="25" length="400"/></edge>
  <connection from="ab" to="bc" fromLane="0" toLane="0"/>
</net>
"""
OWN = """name: own
backend: sumo
road:
  type: net
  net_file: mini.net.xml
  routes:
    main: {edges: [ab, bc], flow: 1200}
traffic:
  drivers:
    - {name: car, share: 1.0, params: {length: 12}}
controlled: {count: 2}
action: {mode: accel_lane}
timing: {horizon: 20}
splits:
  train: {}
  busy: {road: {routes: {main: {edges: [ab, bc], flow: 2000}}}}
"""


def test_an_own_network_scenario_hashes_as_before(tmp_path):
    (tmp_path / "mini.net.xml").write_text(NET)
    (tmp_path / "own.yaml").write_text(OWN)
    assert envs.load_scenario(tmp_path / "own.yaml").hash == "d23f730fde91471d"
