"""``testbed generate --count N --seed S [size options] --out DIR``: random scenario files.

Each file is the scenario format's own YAML, readable and editable, named after its size
class, index and seed, and passes ``testbed validate``; the same seed writes the same files
(:mod:`testbed.model.generate`). Files are written atomically; an existing file is never
overwritten.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from testbed import files
from testbed.commands import whole_number
from testbed.errors import InputError
from testbed.model import generate, topology


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 20x20") from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a width and height >= 1")
    return w, h


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value < 0.5:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a share of the waypoints in [0, 0.5)")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = generate.Params()
    p.add_argument("--count", type=whole_number(1), required=True, help="how many scenario files")
    p.add_argument("--seed", type=whole_number(0), required=True, help="the seed they are all drawn from")
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write them to")
    p.add_argument("--uavs", type=whole_number(1), default=d.uavs, help="UAVs (default %(default)s)")
    p.add_argument("--targets", type=whole_number(1), default=d.targets, help="targets (default %(default)s)")
    p.add_argument("--relays", type=whole_number(0), default=d.relays, help="relays, a backbone from home (default %(default)s)")
    p.add_argument("--map", type=_size, default=(d.width, d.height), metavar="WxH", help="map size (default 20x20)")
    p.add_argument("--spacing", type=whole_number(1), default=d.spacing, help="waypoint pitch (default %(default)s)")
    p.add_argument("--moves", type=int, choices=(4, 8), default=d.moves, help="neighbours per move (default %(default)s)")
    p.add_argument("--blocked", type=_share, default=d.blocked, metavar="F",
                   help="share of the waypoints blocked, never cutting a target off (default %(default)s)")
    p.add_argument("--faults", type=whole_number(0), default=d.faults,
                   help="relay failures, aborts and UAV radio failures at random steps (default %(default)s)")
    p.add_argument("--traffic", type=whole_number(0), default=d.traffic, help="background flows (default %(default)s)")
    p.add_argument("--range", type=float, default=d.range, help="radio range (default %(default)s)")
    p.add_argument("--starts", choices=("home", "random"), default=d.starts, help="where UAVs launch (default %(default)s)")
    p.add_argument("--names", choices=("plain", "unusual"), default=d.name_style,
                   help="r1, u1, t1 or long legal names (default %(default)s)")


def run(args: argparse.Namespace) -> int:
    try:
        params = generate.Params(
            uavs=args.uavs, targets=args.targets, relays=args.relays, width=args.map[0], height=args.map[1],
            spacing=args.spacing, moves=args.moves, blocked=args.blocked, faults=args.faults, traffic=args.traffic,
            range=args.range, starts=args.starts, name_style=args.names,
        )
    except ValueError as err:
        raise InputError(f"the scenario class: {err}") from None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"--out {out}: cannot create it ({err.strerror})") from None
    try:
        scenarios, replaced = generate.generate(params, args.count, args.seed)
    except generate.Unsuitable as err:
        raise InputError(f"{err} (a larger map, fewer relays or a longer range may fit)") from None
    written = []
    for data in scenarios:
        path = out / f"{data['name']}.yaml"
        if path.exists():
            raise InputError(f"{path}: exists (generated files never overwrite others)")
        topology.parse(data, str(path))  # every file written is valid: a bug here raises
        files.write_bytes(path, yaml.safe_dump(data, sort_keys=False, default_flow_style=None).encode())
        written.append(path)
    print(f"wrote {len(written)} scenarios of class {params.tag()} to {out}"
          + (f" ({replaced} unsuitable draws replaced)" if replaced else ""), file=sys.stderr)
    for path in written:
        print(path)
    return 0
