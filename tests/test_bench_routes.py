"""scripts/bench_routes.py: its cases are the missions they say (pure; no emulator run)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import networkx as nx
import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "bench_routes.py"
spec = importlib.util.spec_from_file_location("bench_routes", SCRIPT)
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def _graph(relays, paths) -> nx.Graph:
    """Home, relays and each UAV at its last point, linked within range 1 (the cases' radios)."""
    points = {"base": (0, 0), **dict(relays), **{u: p[-1] for u, p in paths.items()}}
    g = nx.Graph()
    g.add_nodes_from(points)
    g.add_edges_from((a, b) for a in points for b in points if a < b and math.dist(points[a], points[b]) <= 1.0)
    return g


@pytest.mark.parametrize("n", [1, 3, 7, 12, 30])
def test_a_crowd_keeps_the_three_hop_route_and_adds_n_radios_in_reach_of_it(n):
    relays, targets, paths, steps, height = bench.scenario(f"crowd{n}")
    side = [name for name, _ in relays if name.startswith("s")]
    assert len(side) == n and len({p for _, p in relays}) == len(relays)
    assert all(0 <= y <= height for _, (_, y) in relays)
    g = _graph(relays, paths)
    assert nx.is_connected(g)  # every idle relay floods its routing traffic into the chain
    assert list(nx.all_shortest_paths(g, "u1", "base")) == [["u1", "r2", "r1", "base"]]
    assert targets == [("t1", (3, 0))] and paths == {"u1": [(3, 1), (3, 0)]}


def test_unknown_cases_are_refused():
    assert bench.scenario("crowd0") is None and bench.scenario("crowd31") is None and bench.scenario("crowd") is None
    assert bench.main(["--cases", "crowd99"]) == 2
