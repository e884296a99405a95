"""``testbed validate TOPOLOGY...``: load each file; print a summary line, or the first error."""

from __future__ import annotations

import argparse
import sys

from testbed.errors import TopologyError
from testbed.model import geometry, topology


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("topologies", nargs="+", metavar="TOPOLOGY", help="scenario YAML files")


def run(args: argparse.Namespace) -> int:
    status = 0
    for path in args.topologies:
        try:
            topo = topology.load(path)
        except TopologyError as err:
            print(f"testbed validate: {err}", file=sys.stderr)
            status = 2
            continue
        counts = [(len(geometry.waypoints(topo.map)), "waypoint"), (len(topo.relays), "relay"),
                  (len(topo.uavs), "UAV"), (len(topo.targets), "target"), (len(topo.events), "event"),
                  (len(topo.traffic), "flow")]
        print(f"{path}: ok: {topo.name}: " + ", ".join(_count(n, noun) for n, noun in counts))
    return status


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" if n == 1 else f"{n} {noun}s"
