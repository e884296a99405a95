"""First plans with bridges, in Python: some UAVs fly to a station in contact with home and
hover there, so that the others deliver from farther out (decomposition into stations,
then assignment and routing for the rest).

agent.routes lets every UAV deliver only where fixed radios reach home, so it balances the
targets over the whole team and each UAV flies back into that zone. The best plans at
scale do otherwise: on a generated 4 UAV x 10 target map (scripts/bench_planner.py --scale,
optimum 15 steps) a 16-step plan of the whole program has two UAVs photograph the eight
targets far from the relays while the other two stand in a chain between them and the
relays, and the optimum ends with three UAVs in a chain. This module builds such plans: it
chooses a chain of one or two station waypoints, the first within the zone where
fixed radios reach home and each next one within radio range of the one before, gives the
station UAVs no targets, routes the others with agent.routes as if the chain's cover were
part of the zone from the start, and scores the whole plan by replaying it
(agent.validate), which knows when each station UAV really arrives and what the network
then carries. It is deterministic and bounded by a number of agent.routes evaluations,
never by the clock.
"""

from __future__ import annotations

from msgspec.structs import replace

from agent import facts
from agent.routes import Router, plan_routes
from agent.validate import Replay, Replayer
from testbed.model import geometry
from testbed.model.topology import Pos, Topology

FIRST = 5  # single stations whose best chains of two are tried
ROUTE_EVALUATIONS = 2_000  # agent.routes evaluations per candidate (it converges well before)


def bridged_paths(
    topo: Topology, replayer: Replayer, evaluations: int,
) -> tuple[dict[str, list[Pos]] | None, Replay | None, int, int]:
    """The best bridged plan found before ``evaluations`` agent.routes evaluations are spent
    (one candidate may go up to ROUTE_EVALUATIONS beyond): (paths, their replay, route
    evaluations spent, candidates replayed); (None, None, ...) when none brings every
    picture home or the team is too small to leave anyone at a station. Stations nearer the
    targets are tried first, so a small budget tries the likeliest ones."""
    uavs = sorted(topo.uav_names)
    if len(uavs) < 2 or not topo.targets:
        return None, None, 0, 0
    waypoints = geometry.waypoints(topo.map)
    r2 = topo.radio.range ** 2
    zone = {p for p in waypoints if replayer.in_home_zone(p)}
    cover = {q: frozenset(w for w in waypoints if geometry.dist2(w, q) <= r2) for q in waypoints}
    spent = [0, 0]  # route evaluations, replays
    best: tuple[tuple[int, ...], dict[str, list[Pos]], Replay] | None = None

    def attempt(chain: list[Pos]) -> tuple[int, ...] | None:
        nonlocal best
        if spent[0] >= evaluations:
            return None
        paths = _plan(topo, replayer, uavs, chain, zone, cover, spent)
        replay = replayer.replay(paths)
        spent[1] += 1
        if not replay.complete:
            return None
        cost = tuple(replay.cost() or ())
        if best is None or cost < best[0]:
            best = (cost, paths, replay)
        return cost

    # Stations one UAV can hold alone: zone waypoints whose cover reaches beyond the zone,
    # those nearest to the targets first (sum of lattice distances; ties by waypoint).
    targets = [tuple(p) for p in topo.target_positions.values()]
    far = 1 << 20

    def nearness(q: Pos) -> tuple[int, Pos]:
        d = facts.lattice_distances(topo, q)
        return (sum(d.get(t, far) for t in targets), q)

    frontier = sorted((q for q in zone if cover[q] - zone), key=nearness)
    singles = sorted((c, q) for q in frontier if (c := attempt([q])) is not None)
    if len(uavs) >= 3:
        for _, first in singles[:FIRST]:
            for second in sorted(cover[first] - zone, key=nearness):
                if cover[second] - zone - cover[first]:
                    attempt([first, second])
    if best is None:
        return None, None, spent[0], spent[1]
    return best[1], best[2], spent[0], spent[1]


def _plan(
    topo: Topology, replayer: Replayer, uavs: list[str], chain: list[Pos], zone: set[Pos],
    cover: dict[Pos, frozenset[Pos]], spent: list[int],
) -> dict[str, list[Pos]]:
    """Each station gets the UAV that reaches it first (ties by name) and it flies straight
    there; the others share every target, routed to deliver anywhere in the zone or the
    chain's cover."""
    free, stationed = list(uavs), []
    for q in chain:
        u = min(free, key=lambda v: (len(geometry.shortest_path(topo.map, tuple(topo.uav_starts[v]), q)), v))
        free.remove(u)
        stationed.append(u)
    sub = replace(topo, uavs=tuple(u for u in topo.uavs if u.name in free))
    router = Router(sub, "aware", replayer)
    router.zone = set(zone).union(*(cover[q] for q in chain))
    routes, used = plan_routes(router, ROUTE_EVALUATIONS)
    spent[0] += used
    paths = router.paths(routes)
    for u, q in zip(stationed, chain, strict=True):
        paths[u] = geometry.shortest_path(topo.map, tuple(topo.uav_starts[u]), q)
    return paths
