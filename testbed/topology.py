"""The scenario model: a topology YAML file, validated into a frozen, typed value.

Pure: no sockets, no processes. ``load(path)`` is the only entry point most code needs;
``parse(data, file)`` validates an already-loaded mapping (tests use it). Every error is a
:class:`~testbed.errors.TopologyError` naming the file, the key path, the bad value and what
was expected. The format is specified in ``shared/topology-format.md``; defaults live here.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
)

from testbed.errors import TopologyError

NAME_PATTERN = r"^[a-z][a-z0-9_-]{0,31}$"
_NAME_RE = re.compile(NAME_PATTERN)
MAX_WAYPOINTS = 40_000  # beyond this the ASP ground programs stop being practical
MAX_STEPS = 1000

Name = Annotated[StrictStr, Field(pattern=NAME_PATTERN)]
Pos = tuple[StrictInt, StrictInt]
Number = StrictFloat  # accepts ints too, never strings or booleans


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MapSpec(_Model):
    width: Annotated[StrictInt, Field(ge=1, le=10_000)]
    height: Annotated[StrictInt, Field(ge=1, le=10_000)]
    spacing: Annotated[StrictInt, Field(ge=1, le=10_000)] = 1
    moves: Literal[4, 8] = 4
    blocked: tuple[Pos, ...] = ()


class RadioSpec(_Model):
    range: Annotated[Number, Field(gt=0, le=100_000)]
    bandwidth_kbps: Annotated[Number, Field(gt=0, le=1_000_000)] = 512.0
    delay_ms: Annotated[Number, Field(ge=0, le=10_000)] = 5.0
    loss: Annotated[Number, Field(ge=0, le=1)] = 0.0
    loss_edge: Annotated[Number, Field(ge=0, le=1)] = 0.0
    queue_kb: Annotated[Number, Field(gt=0, le=1_000_000)] = 256.0


class NodeSpec(_Model):
    name: Name
    pos: Pos


class UavSpec(_Model):
    name: Name
    start: Pos | None = None


class TargetSpec(_Model):
    name: Name
    pos: Pos


class ImagesSpec(_Model):
    size_kb: Annotated[Number, Field(gt=0, le=100_000)] = 48.0


class ClockSpec(_Model):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    step_seconds: Annotated[Number, Field(gt=0, le=3600)] = 5.0
    time_scale: Annotated[Number, Field(gt=0, le=10_000)] = 10.0
    max_steps: Annotated[StrictInt, Field(ge=1, le=MAX_STEPS)] = 60


class RoutingSpec(_Model):
    hello_interval: Annotated[Number, Field(gt=0, le=3600)] = 0.2
    tc_interval: Annotated[Number, Field(gt=0, le=3600)] = 0.4
    hold_factor: Annotated[StrictInt, Field(ge=1, le=100)] = 3


class FailEvent(_Model):
    step: Annotated[StrictInt, Field(ge=0, le=MAX_STEPS)]
    fail: Annotated[tuple[Name, ...], Field(min_length=1)]


class RecoverEvent(_Model):
    step: Annotated[StrictInt, Field(ge=0, le=MAX_STEPS)]
    recover: Annotated[tuple[Name, ...], Field(min_length=1)]


class AbortEvent(_Model):
    step: Annotated[StrictInt, Field(ge=0, le=MAX_STEPS)]
    abort: Name


class DivertEvent(_Model):
    step: Annotated[StrictInt, Field(ge=0, le=MAX_STEPS)]
    divert: Name
    to: Pos


Event = FailEvent | RecoverEvent | AbortEvent | DivertEvent
_EVENT_KINDS: dict[str, type[_Model]] = {
    "fail": FailEvent,
    "recover": RecoverEvent,
    "abort": AbortEvent,
    "divert": DivertEvent,
}


class TrafficSpec(_Model):
    name: Name
    from_: Annotated[Name, Field(alias="from")]
    to: Name
    kbps: Annotated[Number, Field(gt=0, le=1_000_000)]
    start_step: Annotated[StrictInt, Field(ge=0, le=MAX_STEPS)] = 0
    stop_step: Annotated[StrictInt, Field(ge=0, le=MAX_STEPS)] | None = None

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class MiddlewareSpec(_Model):
    mission_aware: bool = True


class PlannerSpec(_Model):
    horizon: Annotated[StrictInt, Field(ge=1, le=MAX_STEPS)] | None = None
    time_limit_s: Annotated[Number, Field(gt=0, le=86_400)] = 30.0


class Topology(_Model):
    """A validated scenario. Use :func:`load`; the properties give the derived views."""

    name: Name
    description: StrictStr = ""
    seed: Annotated[StrictInt, Field(ge=0, le=2**32 - 1)] = 0
    map: MapSpec
    radio: RadioSpec
    home: NodeSpec
    relays: tuple[NodeSpec, ...] = ()
    uavs: Annotated[tuple[UavSpec, ...], Field(min_length=1)]
    targets: Annotated[tuple[TargetSpec, ...], Field(min_length=1)]
    images: ImagesSpec = ImagesSpec()
    clock: ClockSpec = ClockSpec()
    routing: RoutingSpec = RoutingSpec()
    events: tuple[Any, ...] = ()  # each an Event; validated per kind in parse()
    traffic: tuple[TrafficSpec, ...] = ()
    middleware: MiddlewareSpec = MiddlewareSpec()
    planner: PlannerSpec = PlannerSpec()

    # -- derived views -------------------------------------------------------------------
    @property
    def radios(self) -> tuple[str, ...]:
        """Every radio node, in a fixed order: home, relays, UAVs."""
        return (self.home.name, *(r.name for r in self.relays), *(u.name for u in self.uavs))

    @property
    def uav_names(self) -> tuple[str, ...]:
        return tuple(u.name for u in self.uavs)

    @property
    def relay_names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.relays)

    @property
    def fixed_positions(self) -> dict[str, Pos]:
        """Positions of the radios that never move: home and relays."""
        return {self.home.name: self.home.pos, **{r.name: r.pos for r in self.relays}}

    @property
    def uav_starts(self) -> dict[str, Pos]:
        return {u.name: (u.start if u.start is not None else self.home.pos) for u in self.uavs}

    @property
    def horizon(self) -> int:
        return self.planner.horizon if self.planner.horizon is not None else self.clock.max_steps

    @property
    def target_positions(self) -> dict[str, Pos]:
        return {t.name: t.pos for t in self.targets}


# ---------------------------------------------------------------------------------------
def load(path: str | Path) -> Topology:
    """Read and validate a topology file; raise :class:`TopologyError` on any problem."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TopologyError(file, "", file, "an existing topology file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise TopologyError(file, "", file, f"a readable UTF-8 file ({err.__class__.__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "document"
        problem = getattr(err, "problem", None) or "syntax error"
        raise TopologyError(file, where, problem, "well-formed YAML") from None
    return parse(data, file)


def parse(data: object, file: str = "<topology>") -> Topology:
    """Validate a mapping as loaded from YAML."""
    if not isinstance(data, dict):
        raise TopologyError(file, "", data, "a mapping at the top level")
    events = data.get("events", ())
    if events is None:
        events = ()
    if not isinstance(events, list | tuple):
        raise TopologyError(file, "events", events, "a list of events")
    parsed_events = tuple(_parse_event(file, i, e) for i, e in enumerate(events))
    try:
        topo = Topology.model_validate({**data, "events": ()})
    except ValidationError as err:
        raise _topology_error(file, err) from None
    topo = topo.model_copy(update={"events": parsed_events})
    _check_semantics(file, topo)
    return topo


def _parse_event(file: str, index: int, raw: object) -> Event:
    key = f"events[{index}]"
    if not isinstance(raw, dict):
        raise TopologyError(file, key, raw, "a mapping with step and one of fail/recover/abort/divert")
    kinds = [k for k in _EVENT_KINDS if k in raw]
    if len(kinds) != 1:
        raise TopologyError(file, key, sorted(raw), "exactly one of fail, recover, abort, divert")
    try:
        return _EVENT_KINDS[kinds[0]].model_validate(raw)  # type: ignore[return-value]
    except ValidationError as err:
        raise _topology_error(file, err, prefix=key) from None


def _topology_error(file: str, err: ValidationError, prefix: str = "") -> TopologyError:
    first = err.errors()[0]
    loc = [str(p) for p in first["loc"]]
    # Unions (e.g. ``int | None``) add the member type to the location; drop it.
    loc = [p for p in loc if p not in {"int", "float", "str", "none", "tuple[int,int]"}]
    key = prefix
    for part in loc:
        if part.isdigit():
            key += f"[{part}]"
        else:
            key += ("." if key else "") + ("from" if part == "from_" else part)
    kind = first["type"]
    if kind == "missing":
        return TopologyError(file, key, None, "this required key to be present")
    if kind == "extra_forbidden":
        return TopologyError(file, key, first["input"], "no such key (unknown keys are not allowed)")
    if kind == "string_pattern_mismatch":
        return TopologyError(file, key, first["input"], f"a name matching {NAME_PATTERN}")
    return TopologyError(file, key, first["input"], _expected(first["msg"]))


def _expected(msg: str) -> str:
    text = msg.removeprefix("Input should be ").removeprefix("Value should be ")
    return text[:1].lower() + text[1:]


def _check_semantics(file: str, topo: Topology) -> None:
    """Cross-field rules: lattice, uniqueness, references, ranges of steps."""
    m = topo.map
    cols, rows = m.width // m.spacing + 1, m.height // m.spacing + 1
    if cols * rows > MAX_WAYPOINTS:
        raise TopologyError(file, "map.spacing", m.spacing, f"at most {MAX_WAYPOINTS} waypoints (got {cols * rows})")

    def on_lattice(key: str, pos: Pos) -> None:
        x, y = pos
        if not (0 <= x <= m.width and 0 <= y <= m.height):
            raise TopologyError(file, key, list(pos), f"a point inside the map [0, {m.width}] x [0, {m.height}]")
        if x % m.spacing or y % m.spacing:
            raise TopologyError(file, key, list(pos), f"a waypoint: coordinates multiple of map.spacing={m.spacing}")

    blocked = set()
    for i, p in enumerate(m.blocked):
        on_lattice(f"map.blocked[{i}]", p)
        blocked.add(tuple(p))

    on_lattice("home.pos", topo.home.pos)
    for i, r in enumerate(topo.relays):
        on_lattice(f"relays[{i}].pos", r.pos)
    for i, t in enumerate(topo.targets):
        on_lattice(f"targets[{i}].pos", t.pos)
        if tuple(t.pos) in blocked:
            raise TopologyError(file, f"targets[{i}].pos", list(t.pos), "a target that is not on a blocked point")
    for i, u in enumerate(topo.uavs):
        start = u.start if u.start is not None else topo.home.pos
        key = f"uavs[{i}].start" if u.start is not None else "home.pos"
        on_lattice(key, start)
        if tuple(start) in blocked:
            raise TopologyError(file, key, list(start), f"a start for {u.name} that is not a blocked point")

    seen: dict[str, str] = {}
    named = [("home.name", topo.home.name)]
    named += [(f"relays[{i}].name", r.name) for i, r in enumerate(topo.relays)]
    named += [(f"uavs[{i}].name", u.name) for i, u in enumerate(topo.uavs)]
    named += [(f"targets[{i}].name", t.name) for i, t in enumerate(topo.targets)]
    for key, name in named:
        if name in seen:
            raise TopologyError(file, key, name, f"a name not already used by {seen[name]}")
        seen[name] = key

    radios, uavs = set(topo.radios), set(topo.uav_names)
    max_steps = topo.clock.max_steps
    for i, ev in enumerate(topo.events):
        key = f"events[{i}]"
        if ev.step > max_steps:
            raise TopologyError(file, f"{key}.step", ev.step, f"a step within clock.max_steps={max_steps}")
        if isinstance(ev, FailEvent | RecoverEvent):
            field = "fail" if isinstance(ev, FailEvent) else "recover"
            for j, n in enumerate(getattr(ev, field)):
                if n not in radios:
                    raise TopologyError(file, f"{key}.{field}[{j}]", n, "the name of a radio node (home, relay or UAV)")
        elif isinstance(ev, AbortEvent):
            if ev.abort not in uavs:
                raise TopologyError(file, f"{key}.abort", ev.abort, "the name of a UAV")
        elif isinstance(ev, DivertEvent):
            if ev.divert not in uavs:
                raise TopologyError(file, f"{key}.divert", ev.divert, "the name of a UAV")
            on_lattice(f"{key}.to", ev.to)
            if tuple(ev.to) in blocked:
                raise TopologyError(file, f"{key}.to", list(ev.to), "a point that is not blocked")

    flows: set[str] = set()
    for i, f in enumerate(topo.traffic):
        key = f"traffic[{i}]"
        if f.name in flows:
            raise TopologyError(file, f"{key}.name", f.name, "a flow name not already used")
        flows.add(f.name)
        for field, node in (("from", f.from_), ("to", f.to)):
            if node not in radios:
                raise TopologyError(file, f"{key}.{field}", node, "the name of a radio node")
        if f.from_ == f.to:
            raise TopologyError(file, f"{key}.to", f.to, "a node other than the flow's source")
        if f.stop_step is not None and f.stop_step <= f.start_step:
            raise TopologyError(file, f"{key}.stop_step", f.stop_step, f"a step after start_step={f.start_step}")

    if topo.planner.horizon is not None and topo.planner.horizon > max_steps:
        raise TopologyError(file, "planner.horizon", topo.planner.horizon, f"at most clock.max_steps={max_steps}")


def is_valid_name(name: str) -> bool:
    """True when ``name`` may become a file name or an ASP constant."""
    return bool(_NAME_RE.match(name))
