"""Random scenarios, reproducible from a seed: what ``testbed generate`` writes.

Pure: :func:`scenario` returns the scenario as the plain data of a topology file (the
format's own keys), :func:`generate` a list of them. What a generated scenario always is:

- *valid*: it passes :func:`testbed.model.topology.parse` (``testbed validate``);
- *connected where it matters*: the relays form a backbone grown from home, each relay in
  range of home or of an earlier relay; blocked cells never cut a UAV off from a target,
  from home or from another UAV's start (checked on the lattice, with the map's moves);
- *a network problem*: every target lies beyond the range of home and of every relay, at a
  lattice distance from the backbone of at most ``reach`` ranges, so a UAV must fly to it
  and bring its picture back into contact;
- *solvable within its horizon*: ``clock.max_steps`` is set from a plan that every strategy
  can fly (one UAV visits every target in turn and flies home), with room to spare, so the
  optimum is within reach of the planner.

Names follow the scenario format and are short; ``name_style="unusual"`` picks legal but
unusual names (digits, dashes, underscores, 32 characters) to shake out code that assumes
``r1``, ``u1``.
"""

from __future__ import annotations

import math
import random
import re
from collections import deque
from dataclasses import dataclass
from typing import Any

from testbed.model.geometry import dist2

MAX_TRIES = 200  # attempts at one placement before the scenario is given up (and replaced)


@dataclass(frozen=True)
class Params:
    """The size class of a generated scenario (the command line's options)."""

    uavs: int = 2
    targets: int = 4
    relays: int = 3
    width: int = 20
    height: int = 20
    spacing: int = 2
    moves: int = 4
    blocked: float = 0.0  # share of the free waypoints that are blocked
    faults: int = 0  # relay failures, aborts, UAV radio failures, at random steps
    traffic: int = 0  # background flows between random radios
    range: float = 7.0
    starts: str = "home"  # home | random: where the UAVs are launched
    name_style: str = "plain"  # plain | unusual
    reach: float = 2.0  # targets lie at most this many ranges (lattice distance) from the backbone

    def __post_init__(self) -> None:
        if self.uavs < 1 or self.targets < 1 or self.relays < 0:
            raise ValueError("at least one UAV and one target; relays >= 0")
        if self.moves not in (4, 8) or self.spacing < 1 or self.width < self.spacing or self.height < self.spacing:
            raise ValueError("moves is 4 or 8; the map holds at least 2 x 2 waypoints")
        if not 0.0 <= self.blocked < 0.5:
            raise ValueError("blocked is a share of the waypoints in [0, 0.5)")
        if self.faults < 0 or self.traffic < 0 or not self.range > 0 or self.reach < 1:
            raise ValueError("faults, traffic >= 0; range > 0; reach >= 1")
        if self.starts not in ("home", "random") or self.name_style not in ("plain", "unusual"):
            raise ValueError("starts is home or random; name_style plain or unusual")

    def tag(self) -> str:
        """A short, name-safe label of the size class: ``u2t4r3-20x20``, ``-f1`` with faults."""
        faults = f"-f{self.faults}" if self.faults else ""
        return f"u{self.uavs}t{self.targets}r{self.relays}-{self.width}x{self.height}{faults}"

    def label(self) -> str:
        """The whole class in one token: the tag and every parameter that differs from the
        default (``u2t3r2-10x10-f1-rg4``). Summaries group generated scenarios by it."""
        d = Params()
        extra = [
            f"s{self.spacing}" if self.spacing != d.spacing else "",
            f"m{self.moves}" if self.moves != d.moves else "",
            f"b{self.blocked:g}" if self.blocked != d.blocked else "",
            f"k{self.traffic}" if self.traffic != d.traffic else "",
            f"rg{self.range:g}" if self.range != d.range else "",
            "anywhere" if self.starts != d.starts else "",
            f"reach{self.reach:g}" if self.reach != d.reach else "",
        ]
        return "-".join([self.tag(), *(e for e in extra if e)])

    def describe(self) -> str:
        """Every parameter, as the description of a generated file records them."""
        return (f"uavs {self.uavs}, targets {self.targets}, relays {self.relays}, map {self.width}x{self.height}, "
                f"spacing {self.spacing}, moves {self.moves}, blocked {self.blocked:g}, faults {self.faults}, "
                f"traffic {self.traffic}, range {self.range:g}, starts {self.starts}, names {self.name_style}, "
                f"reach {self.reach:g}")


DESCRIPTION_PREFIX = "generated: class "  # a generated file's description starts so: see class_of
_CLASS = re.compile(r"^generated: class (\S+) ")


def class_of(description: str | None) -> str | None:
    """The size class a generated file's description names (:meth:`Params.label`), else None."""
    m = _CLASS.match(description or "")
    return m.group(1) if m else None


class Unsuitable(Exception):
    """This draw does not give a scenario with the properties above (the caller redraws)."""


def _lattice(p: Params) -> list[tuple[int, int]]:
    return [(x, y) for x in range(0, p.width + 1, p.spacing) for y in range(0, p.height + 1, p.spacing)]


def _steps(p: Params) -> list[tuple[int, int]]:
    s = p.spacing
    out = [(s, 0), (-s, 0), (0, s), (0, -s)]
    return out + ([(s, s), (s, -s), (-s, s), (-s, -s)] if p.moves == 8 else [])


def _distances(p: Params, free: set[tuple[int, int]], src: tuple[int, int]) -> dict[tuple[int, int], int]:
    """Moves from ``src`` to every free waypoint it reaches."""
    dist = {src: 0}
    queue = deque([src])
    steps = _steps(p)
    while queue:
        a = queue.popleft()
        for dx, dy in steps:
            b = (a[0] + dx, a[1] + dy)
            if b in free and b not in dist:
                dist[b] = dist[a] + 1
                queue.append(b)
    return dist


def _names(rng: random.Random, kind: str, n: int, style: str, taken: set[str]) -> list[str]:
    out = []
    for i in range(n):
        if style == "plain":
            name = {"relay": f"r{i + 1}", "uav": f"u{i + 1}", "target": f"t{i + 1}"}[kind]
        else:
            while True:
                stem = {"relay": "relay", "uav": "uav", "target": "target"}[kind]
                name = f"{stem}-{rng.randrange(10**6)}_{i}" + ("x" * rng.randrange(0, 12))
                name = name[:32]
                if name not in taken:
                    break
        taken.add(name)
        out.append(name)
    return out


def scenario(p: Params, seed: int, name: str) -> dict[str, Any]:
    """One scenario of size class ``p`` drawn from ``seed`` (< 2**32, which becomes its own
    ``seed``); raises :class:`Unsuitable`."""
    rng = random.Random(seed)
    lattice = _lattice(p)
    home = (0, 0) if rng.random() < 0.5 else rng.choice(lattice)
    r2 = p.range * p.range
    taken = {"base"}
    home_name = "base" if p.name_style == "plain" else f"home_{rng.randrange(10**4)}"
    taken.add(home_name)

    # The backbone: each relay in range of home or of an earlier relay, on a free point.
    backbone = [home]
    relays: list[tuple[int, int]] = []
    for _ in range(p.relays):
        for attempt in range(MAX_TRIES):
            anchor = rng.choice(backbone)
            cand = rng.choice(lattice)
            near = r2 / 4 if attempt < MAX_TRIES // 2 else 0  # spread out first: over half a range away
            if cand not in backbone and near < dist2(anchor, cand) <= r2:
                backbone.append(cand)
                relays.append(cand)
                break
        else:
            raise Unsuitable("no room for the relay backbone")

    def covered(q: tuple[int, int]) -> bool:
        return any(dist2(q, b) <= r2 for b in backbone)

    # Blocked cells: never on home, a relay, or (below) a target or a start.
    free = set(lattice)
    uncovered = [q for q in lattice if not covered(q)]
    if len(uncovered) < p.targets:
        raise Unsuitable("the backbone covers the map: no room for targets beyond its range")
    from_home = _distances(p, free, home)
    reach_moves = max(1, math.ceil(p.reach * p.range / p.spacing))
    near_enough = [q for q in uncovered if q in from_home and min(
        max(abs(q[0] - b[0]), abs(q[1] - b[1])) for b in backbone) <= reach_moves * p.spacing]
    if len(near_enough) < p.targets:
        raise Unsuitable("too few waypoints beyond the backbone's range and within reach")
    targets = rng.sample(near_enough, p.targets)
    starts = [home] * p.uavs if p.starts == "home" else [rng.choice(lattice) for _ in range(p.uavs)]
    keep = {home, *relays, *targets, *starts}
    n_blocked = int(p.blocked * len(lattice))
    blocked: list[tuple[int, int]] = []
    candidates = [q for q in lattice if q not in keep]
    rng.shuffle(candidates)
    must_reach = sorted({*targets, *starts, home})
    for q in candidates:
        if len(blocked) >= n_blocked:
            break
        trial = free - {q}
        reach = _distances(p, trial, home)
        if all(x in reach for x in must_reach):  # nothing cut off from home (so from each other)
            free = trial
            blocked.append(q)
    dist_home = _distances(p, free, home)
    if not all(x in dist_home for x in must_reach):
        raise Unsuitable("a target or a start is cut off")

    # A plan every strategy can fly: one UAV, from its start, visits each target (nearest
    # first) and flies home. The optimum is no longer; the horizon leaves room beyond it.
    pos, length = starts[0], 0
    left = set(targets)
    while left:
        d = _distances(p, free, pos)
        nxt = min(left, key=lambda q: (d[q], q))
        length += d[nxt]
        pos = nxt
        left.discard(nxt)
    length += dist_home[pos]
    max_steps = min(1000, max(20, 2 * length + 10))

    relay_names = _names(rng, "relay", p.relays, p.name_style, taken)
    uav_names = _names(rng, "uav", p.uavs, p.name_style, taken)
    target_names = _names(rng, "target", p.targets, p.name_style, taken)
    uavs: list[dict[str, Any]] = []
    for u, s in zip(uav_names, starts):
        uavs.append({"name": u} if s == home else {"name": u, "start": list(s)})
    events = _faults(rng, p, relay_names, uav_names, max_steps)
    traffic = _traffic(rng, p, [home_name, *relay_names, *uav_names])
    data: dict[str, Any] = {
        "name": name,
        "description": f"{DESCRIPTION_PREFIX}{p.label()} ({p.describe()}); seed {seed}, {len(blocked)} blocked cells",
        "seed": seed,
        "map": {"width": p.width, "height": p.height, "spacing": p.spacing, "moves": p.moves,
                "blocked": [list(q) for q in sorted(blocked)]},
        "radio": {"range": p.range},
        "home": {"name": home_name, "pos": list(home)},
        "relays": [{"name": n, "pos": list(q)} for n, q in zip(relay_names, relays)],
        "uavs": uavs,
        "targets": [{"name": n, "pos": list(q)} for n, q in zip(target_names, targets)],
        "clock": {"max_steps": max_steps},
    }
    if events:
        data["events"] = events
    if traffic:
        data["traffic"] = traffic
    return data


def _faults(rng: random.Random, p: Params, relays: list[str], uavs: list[str], max_steps: int) -> list[dict]:
    events: list[dict] = []
    last = max(2, max_steps // 3)
    for _ in range(p.faults):
        kind = rng.choice(["relay", "abort", "radio"] if relays else ["abort", "radio"])
        step = rng.randint(1, last)
        if kind == "relay":
            r = rng.choice(relays)
            events.append({"step": step, "fail": [r]})
            if rng.random() < 0.5:
                events.append({"step": min(max_steps, step + rng.randint(2, 8)), "recover": [r]})
        elif kind == "abort":
            events.append({"step": step, "abort": rng.choice(uavs)})
        else:
            u = rng.choice(uavs)
            events.append({"step": step, "fail": [u]})
            events.append({"step": min(max_steps, step + rng.randint(2, 6)), "recover": [u]})
    return sorted(events, key=lambda e: e["step"])


def _traffic(rng: random.Random, p: Params, radios: list[str]) -> list[dict]:
    flows = []
    for i in range(p.traffic):
        a, b = rng.sample(radios, 2)
        flows.append({"name": f"flow{i + 1}", "from": a, "to": b, "kbps": rng.choice([16, 32, 64, 128])})
    return flows


def generate(p: Params, count: int, seed: int, max_redraws: int = 50) -> tuple[list[dict[str, Any]], int]:
    """``count`` scenarios of class ``p`` from ``seed``, and how many draws were replaced
    (an unsuitable draw is skipped and another one made, up to ``max_redraws`` per file)."""
    master = random.Random(seed)
    out, replaced = [], 0
    for i in range(count):
        for _ in range(max_redraws):
            sub = master.randrange(2**32)
            name = f"g{seed % 10**6}-{i:04d}-{p.tag()}"[:32]
            try:
                out.append(scenario(p, sub, name))
                break
            except Unsuitable:
                replaced += 1
        else:
            raise Unsuitable(f"no suitable scenario of class {p.tag()} in {max_redraws} draws")
    return out, replaced
