"""Closed-loop routes: one seeded scenario episode each, grouped by the ability it tests.

    routes = route_set("ci", split="test")         # [Route(name, kind, seed, ability), ...]
    setup = build_setup(r.kind, r.seed, ...)        # the route's map, traffic and expert
    scenario_present(setup)                         # its scenario really is on the route

A route is the expert's path of one episode from the ego's start to the end of the map (as a
Bench2Drive route is a short drive through one scenario), on a map the scenario generator builds
around that scenario. Abilities, as the paper's Bench2Drive table names them:

    merge      merge                                   the ego's lane tapers into traffic
    overtake   overtake                                a broken-down car blocks the lane
    ebrake     emergency_cut_in, emergency_pedestrian  brake hard for a cut-in / a pedestrian
    give_way   give_way, turn_unprotected              priority traffic at a junction
    tsign      traffic_light, turn_protected           traffic lights (the world has no stop signs)
    (none)     free_driving                            cruising: counts in DS and SR, no ability

A named set is the first N routes of one list per split that cycles through the kinds, so the
small sets are prefixes of the big ones (`ci` 9: one per kind, `default` 45, `full` 220 as
Bench2Drive); `easy` is free driving only. Seeds are hashed from (world seed, split, kind, index),
so splits never share a route and a route keeps its seed in every set.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import shapely

from gfexp.data.records import LightState
from gfexp.errors import UserError
from gfexp.world.scenarios import KINDS

ABILITIES: dict[str, tuple[str, ...]] = {
    "merge": ("merge",),
    "overtake": ("overtake",),
    "ebrake": ("emergency_cut_in", "emergency_pedestrian"),
    "give_way": ("give_way", "turn_unprotected"),
    "tsign": ("traffic_light", "turn_protected"),
}
ABILITY_OF = {kind: a for a, kinds in ABILITIES.items() for kind in kinds}
# Route sets: how many routes of the cycling list (or, for `easy`, of free driving alone).
ROUTE_SETS = {"ci": 9, "default": 45, "full": 220, "easy": 3}
EASY_KIND = "free_driving"


@dataclass(frozen=True)
class Route:
    name: str  # "<kind>-<index>", unique within a split
    kind: str
    seed: int
    ability: str | None  # None: free driving


def route_seed(world_seed: int, split: str, kind: str, index: int) -> int:
    digest = hashlib.sha256(f"route/{world_seed}/{split}/{kind}/{index}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def route_set(name: str, *, split: str = "test", world_seed: int = 0, key: str = "eval.closed_loop.routes",
              file: str | None = None) -> list[Route]:
    """The routes of set `name` on `split` (see the module docstring)."""
    if name not in ROUTE_SETS:
        raise UserError("unknown route set", file=file, key=key, value=name, allowed=sorted(ROUTE_SETS))
    n = ROUTE_SETS[name]
    if name == "easy":
        picks = [(EASY_KIND, j) for j in range(n)]
    else:
        picks = [(KINDS[i % len(KINDS)], i // len(KINDS)) for i in range(n)]
    return [Route(f"{kind}-{j}", kind, route_seed(world_seed, split, kind, j), ABILITY_OF.get(kind))
            for kind, j in picks]


# ---- is the scenario on the route? ------------------------------------------------------------------


def scenario_present(setup) -> bool:
    """Whether the episode's defining scenario element meets the ego's route (`Setup` of a route):
    the ramp joins it, the blocker stands on it, the cutter / pedestrian / priority vehicle crosses
    it, a light governs it. Free driving has none and is always True."""
    check = _CHECKS.get(setup.kind)
    return True if check is None else bool(check(setup))


def _route_line(setup) -> shapely.LineString:
    return shapely.LineString(setup.expert.path.xy)


def _vehicle_meets_route(setup, agent_id: int) -> bool:
    path = setup.vehicles.paths[agent_id - 1]  # vehicles are the first agents (ids = index + 1)
    return bool(shapely.LineString(path.xy).distance(_route_line(setup)) < 1.0)


def _merge(setup) -> bool:
    return {setup.meta["ramp_lane"], setup.meta["merged_lane"]} <= set(setup.route)


def _overtake(setup) -> bool:
    blocker = setup.statics[setup.meta["blocker"] - 1 - len(setup.vehicles) - len(setup.pedestrians)]
    lane = setup.map.lanes[setup.meta["from_lane"]]
    on_lane = shapely.LineString(lane.centerline).distance(shapely.Point(blocker[:2])) < lane.width / 2
    ahead = setup.expert.path.project(blocker[None, :2])[0] > setup.expert.s
    return on_lane and ahead and setup.meta["to_lane"] in setup.route


def _cut_in(setup) -> bool:
    return _vehicle_meets_route(setup, setup.meta["cut_in_agent"])


def _pedestrian(setup) -> bool:
    j = setup.meta["pedestrian_agent"] - 1 - len(setup.vehicles)
    walk = shapely.LineString(setup.pedestrians.paths[j].xy)
    return bool(walk.intersects(_route_line(setup)))


def _priority(key: str):
    return lambda setup: _vehicle_meets_route(setup, setup.meta[key])


def _governed(setup, needs_red: bool) -> bool:
    stops = setup.expert.stops
    if not stops:
        return False
    return not needs_red or any((setup.lights[light] == LightState.RED).any() for _, light in stops)


_CHECKS = {
    "merge": _merge,
    "overtake": _overtake,
    "emergency_cut_in": _cut_in,
    "emergency_pedestrian": _pedestrian,
    "give_way": _priority("priority_agent"),
    "turn_unprotected": _priority("oncoming_agent"),
    "traffic_light": lambda s: _governed(s, needs_red=True),
    "turn_protected": lambda s: _governed(s, needs_red=False),
}


assert set(ABILITY_OF) | {EASY_KIND} == set(KINDS), "every scenario kind has an ability or is free driving"
