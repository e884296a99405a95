"""The link model: which radios are linked at a step, and how lossy each link is.

Pure: no sockets, no processes. The broker and the reasoner's tests share it.

Two radios are linked iff both work and their distance is at most ``range``
(``topology-format.md``; compared on squared distances, as :mod:`testbed.model.geometry` does).
The loss probability of a packet on a link of length ``d`` is CORE-like::

    ramp(d) = 0                                          if d <= range / 2
            = loss_edge * (d - range/2) / (range/2)      if range/2 < d <= range
    link_loss(d) = min(1, loss + ramp(d))                (None beyond range)

so ``loss`` is a floor every link pays and ``loss_edge`` is reached exactly at the edge.
Loss is non-decreasing in distance and the same in both directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import networkx as nx

from testbed.model.geometry import dist2

XY = tuple[float, float]


@dataclass(frozen=True, slots=True)
class LinkParams:
    """The radio parameters the link model needs (a subset of ``RadioSpec``)."""

    range: float
    loss: float = 0.0
    loss_edge: float = 0.0

    def __post_init__(self) -> None:
        if not self.range > 0:
            raise ValueError(f"range must be > 0, got {self.range!r}")
        for name in ("loss", "loss_edge"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be within [0, 1], got {value!r}")

    @classmethod
    def from_spec(cls, spec: object) -> "LinkParams":
        """From a :class:`testbed.model.topology.RadioSpec` (or anything with the same fields)."""
        return cls(range=float(spec.range), loss=float(spec.loss), loss_edge=float(spec.loss_edge))  # type: ignore[attr-defined]


def link_loss(d: float, params: LinkParams) -> float | None:
    """Loss probability of one packet over a link of length ``d``; None beyond range."""
    if d < 0:
        raise ValueError(f"distance must be >= 0, got {d!r}")
    rng = params.range
    if d > rng:
        return None
    half = rng / 2.0
    ramp = 0.0 if d <= half else params.loss_edge * (d - half) / half
    return min(1.0, params.loss + ramp)


def _loss_d2(d2: float, params: LinkParams) -> float | None:
    """As :func:`link_loss`, given the squared distance (exact range test on lattice points)."""
    if d2 > params.range * params.range:
        return None
    return link_loss(min(math.sqrt(d2), params.range), params)


def link_graph(positions: Mapping[str, XY], up: Mapping[str, bool], params: LinkParams) -> nx.Graph:
    """The links of one step: a node per radio (down ones included, isolated), an edge per
    link with attributes ``loss`` and ``dist``. A radio missing from ``up`` counts as up."""
    g = nx.Graph()
    names = sorted(positions)
    g.add_nodes_from(names)
    live = [n for n in names if up.get(n, True)]
    r2 = params.range * params.range
    for i, a in enumerate(live):
        pa = positions[a]
        for b in live[i + 1 :]:
            d2 = dist2(pa, positions[b])
            if d2 <= r2:
                loss = _loss_d2(d2, params)
                g.add_edge(a, b, loss=loss, dist=math.sqrt(d2))
    return g


def in_contact(graph: nx.Graph, a: str, b: str) -> bool:
    """True iff a path of links joins ``a`` and ``b`` (a radio is in contact with itself)."""
    if a not in graph or b not in graph:
        return False
    return nx.has_path(graph, a, b)
