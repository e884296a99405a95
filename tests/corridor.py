"""The small corridor scenario the agent tests share: base -- r1 -- r2 along y = 0, range 4."""

from __future__ import annotations

from testbed.model.topology import Topology, parse

THREE_TARGETS = (("t1", 12, 0), ("t2", 12, 4), ("t3", 6, 4))


def corridor(*events: dict, uavs=("u1", "u2"), targets=THREE_TARGETS) -> Topology:
    return parse(
        {
            "name": "corridor",
            "map": {"width": 12, "height": 4, "spacing": 2},
            "radio": {"range": 4.0},
            "home": {"name": "base", "pos": [0, 0]},
            "relays": [{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
            "uavs": [{"name": u} for u in uavs],
            "targets": [{"name": n, "pos": [x, y]} for n, x, y in targets],
            "clock": {"max_steps": 20},
            "events": list(events),
        }
    )
