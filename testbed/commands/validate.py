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
        print(
            f"{path}: ok: {topo.name}: {len(geometry.waypoints(topo.map))} waypoints, "
            f"{len(topo.relays)} relays, {len(topo.uavs)} UAVs, {len(topo.targets)} targets, "
            f"{len(topo.events)} events, {len(topo.traffic)} flows"
        )
    return status
