"""Topology (and state) to ASP facts: sorted, deterministic text for clingo.

Pure: no clingo here. The heavy geometry -- which waypoints each fixed radio covers, which
waypoint pairs are within range, the move graph -- is computed once, here, so that no
encoding ever compares distances per step (see asp/domain.lp for the predicates).

Terms: a location is the tuple ``(X,Y)``; a name is an ASP constant, or a quoted string when
it contains ``-`` (allowed in topology names, not in ASP constants) or is a clingo keyword
(``not``). :func:`name_of` and
:func:`pos_of` turn clingo symbols back into Python values.
"""

from __future__ import annotations

import logging
import math
import re
from collections import deque
from collections.abc import Iterable, Mapping

import clingo

from testbed.model import capacity, geometry
from testbed.model.topology import Pos, Topology

logger = logging.getLogger(__name__)

NETWORKS = ("geometry", "none", "naive")
_CONST = re.compile(r"^[a-z][a-z0-9_]*$")
# Identifiers clingo's parser takes as keywords, not as constants: such a name is quoted.
KEYWORDS = frozenset({"not"})


# --- terms ---------------------------------------------------------------------------------
def term(name: str) -> str:
    """The ASP term for a node or target name (quoted when not a plain constant)."""
    return name if _CONST.match(name) and name not in KEYWORDS else '"' + name + '"'


def loc(p: Pos) -> str:
    return f"({p[0]},{p[1]})"


def name_of(sym: clingo.Symbol) -> str:
    """Inverse of :func:`term`."""
    return sym.string if sym.type == clingo.SymbolType.String else sym.name


def pos_of(sym: clingo.Symbol) -> Pos:
    """Inverse of :func:`loc`."""
    x, y = sym.arguments
    return (x.number, y.number)


def range2(topo: Topology) -> int:
    """The squared range as an integer: dist2 <= range**2 iff dist2 <= floor(range**2)."""
    return math.floor(topo.radio.range * topo.radio.range)


# --- static facts --------------------------------------------------------------------------
def static_facts(topo: Topology, network: str = "geometry", model: str | None = None) -> list[str]:
    """Nodes, targets, the move graph, per ``network`` the radio geometry, and per ``model``
    (default the scenario's ``planner.network``) the capacity facts (:func:`capacity_facts`).

    ``geometry``: near_offset/2, from which asp/domain.lp derives fixed_link/2, covers/2 and
    near/2 once per grounding (the efficient domain); ``none``: no radio geometry (the
    baselines model the network their own way); ``naive``: dist2/3 between every pair of
    waypoints and fixed positions, for asp/naive_domain.lp.
    """
    if network not in NETWORKS:
        raise ValueError(f"network must be one of {NETWORKS}, got {network!r}")
    m = topo.map
    facts: list[str] = [f"range2({range2(topo)})", f"home({term(topo.home.name)})"]
    facts += [f"radio({term(r)})" for r in topo.radios]
    facts += [f"relay({term(r)})" for r in topo.relay_names]
    facts += [f"uav({term(u)})" for u in topo.uav_names]
    facts += [f"contact_source({term(r)})" for r in (topo.home.name, *topo.uav_names)]
    fixed = topo.fixed_positions
    facts += [f"fixed_at({term(r)},{loc(p)})" for r, p in fixed.items()]
    for t, p in topo.target_positions.items():
        facts += [f"target({term(t)})", f"target_at({term(t)},{loc(p)})"]
    wps = geometry.waypoints(m)
    facts += [f"waypoint({loc(p)})" for p in wps]
    for p, qs in geometry.neighbours(m).items():
        facts += [f"next({loc(p)},{loc(q)})" for q in qs]
    if network == "geometry":
        facts += _geometry(topo)
    elif network == "naive":
        points = sorted(set(wps) | set(fixed.values()))
        facts += [f"dist2({loc(a)},{loc(b)},{geometry.dist2(a, b)})" for a in points for b in points]
    if network != "naive":  # the naive domain is the benchmark's instant model
        facts += capacity_facts(topo, model)
    return sorted(facts)


def capacity_facts(topo: Topology, model: str | None = None) -> list[str]:
    """The capacity model's numbers: units/1 and slots/1 (asp/capacity.lp) where a step
    carries whole pictures, quanta/1, need/1, need_relayed/1 and setup_quanta/1
    (asp/airtime.lp) where a picture spans steps; none for the instant model, nor where the
    capacity never binds (:func:`testbed.model.capacity.model`)."""
    if model == "instant" or capacity.model(topo) == "instant":
        return []
    cap = capacity.of(topo)
    if cap.quanta:
        return [f"quanta({cap.quanta})", f"need({cap.need})", f"need_relayed({cap.need_relayed})",
                f"setup_quanta({cap.setup_quanta})"]
    return [f"units({cap.units})", f"slots({cap.slots})"]


def _geometry(topo: Topology) -> list[str]:
    """The lattice offsets within range: domain.lp turns them into near/2, covers/2 and
    fixed_link/2 (every radio sits on the lattice). A handful of facts instead of one per
    pair in range (about 1000 on Exp-4), which clingo would parse on every call."""
    r2, s = range2(topo), topo.map.spacing
    k = math.isqrt(r2) // s
    return [
        f"near_offset({i * s},{j * s})"
        for i in range(-k, k + 1)
        for j in range(-k, k + 1)
        if (i * s) ** 2 + (j * s) ** 2 <= r2
    ]


# --- dynamic facts -------------------------------------------------------------------------
def step_facts(horizon: int, first: int = 0) -> list[str]:
    return [f"step({s})" for s in range(first, horizon + 1)]


def initial_facts(
    topo: Topology,
    positions: Mapping[str, Pos] | None = None,
    down: Iterable[str] = (),
    has: Iterable[tuple[str, str]] = (),
) -> list[str]:
    """init/1 facts: UAV positions (default: their starts), broken radios, held pictures."""
    positions = topo.uav_starts if positions is None else positions
    facts = [f"init(at({term(u)},{loc(p)}))" for u, p in positions.items()]
    facts += [f"init(down({term(r)}))" for r in down]
    facts += [f"init(has({term(n)},{term(t)}))" for n, t in has]
    return sorted(facts)


def lattice_distances(topo: Topology, start: Pos) -> dict[Pos, int]:
    """Moves from ``start`` to every reachable waypoint (BFS over non-blocked waypoints)."""
    nbrs = geometry.neighbours(topo.map)
    start = (start[0], start[1])
    dist = {start: 0}
    queue = deque([start])
    while queue:
        p = queue.popleft()
        for q in nbrs.get(p, ()):
            if q not in dist:
                dist[q] = dist[p] + 1
                queue.append(q)
    return dist


def reach_facts(topo: Topology, horizon: int, positions: Mapping[str, Pos] | None = None) -> list[str]:
    """reach(U,L,D): U can be at L no earlier than D steps from now (D <= horizon only).

    The planner admits h(at(U,L),S) only for D <= S, which removes most of the grid from the
    early steps of the grounding.
    """
    positions = topo.uav_starts if positions is None else positions
    facts = []
    for u, p in positions.items():
        for w, d in lattice_distances(topo, p).items():
            if d <= horizon:
                facts.append(f"reach({term(u)},{loc(w)},{d})")
    return sorted(facts)


def mission_facts(topo: Topology, horizon: int, network: str = "geometry") -> list[str]:
    """Everything the mission planner grounds with: statics, steps 0..horizon, the start."""
    facts = static_facts(topo, network) + step_facts(horizon) + initial_facts(topo)
    facts += reach_facts(topo, horizon)
    return sorted(facts)


def program(facts: Iterable[str]) -> str:
    """Facts as program text, one per line."""
    return "".join(f"{f}.\n" for f in facts)
