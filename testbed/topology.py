"""The scenario model: a topology YAML file, validated into a frozen, typed value.

Pure: no sockets, no processes. ``load(path)`` is the only entry point most code needs;
``parse(data, file)`` validates an already-loaded mapping (tests use it). Every error is a
:class:`~testbed.errors.TopologyError` naming the file, the key path, the bad value and what
was expected. The format is specified in ``shared/topology-format.md``; defaults live here.
"""

from __future__ import annotations

import functools
import re
import reprlib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    StrictStr,
    ValidationError,
)
from pydantic_core import PydanticCustomError

from testbed.errors import TopologyError

NAME_PATTERN = r"^[a-z][a-z0-9_-]{0,31}$"
_NAME_RE = re.compile(NAME_PATTERN)
MAX_WAYPOINTS = 40_000  # beyond this the ASP ground programs stop being practical
MAX_STEPS = 1000

Name = Annotated[StrictStr, Field(pattern=NAME_PATTERN)]
Pos = tuple[StrictInt, StrictInt]
Number = Annotated[StrictFloat, Field(allow_inf_nan=False)]  # ints too; never strings, booleans, inf, nan


def _four_or_eight(value: int) -> int:
    if value not in (4, 8):
        raise PydanticCustomError("literal_error", "Input should be 4 or 8")
    return value


Moves = Annotated[StrictInt, AfterValidator(_four_or_eight)]  # a Literal would accept 4.0


class _Model(BaseModel):
    # Validators are built on first validation: node processes, which get the parsed model
    # from their zygote (testbed.zygote), never build them.
    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)


class MapSpec(_Model):
    width: Annotated[StrictInt, Field(ge=1, le=10_000)]
    height: Annotated[StrictInt, Field(ge=1, le=10_000)]
    spacing: Annotated[StrictInt, Field(ge=1, le=10_000)] = 1
    moves: Moves = 4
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

    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)  # no populate_by_name: `from_` is a typo


class MiddlewareSpec(_Model):
    mission_aware: StrictBool = True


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
    from testbed.rundir import NotRegularFile, read_bounded

    file = str(path)
    try:
        text = read_bounded(path).decode("utf-8")
    except FileNotFoundError:
        raise TopologyError(file, "", file, "an existing topology file") from None
    except NotRegularFile:
        raise TopologyError(file, "", file, "a regular file (not a FIFO, device or directory)") from None
    except UnicodeDecodeError as err:
        byte = err.object[err.start]
        raise TopologyError(file, "", f"byte 0x{byte:02x} at offset {err.start}", "a UTF-8 text file") from None
    except ValueError as err:  # too large to be a scenario
        raise TopologyError(file, "", file, f"a topology file, not one {err}") from None
    except OSError as err:
        raise TopologyError(file, "", file, f"a readable file ({err.strerror or err.__class__.__name__})") from None
    import yaml  # here, not at the top: node processes get the parsed model and never need it

    try:
        data = yaml.load(text, Loader=_safe_loader())  # noqa: S506 - a SafeLoader subclass
    except yaml.reader.ReaderError as err:
        raise TopologyError(
            file, f"position {err.position}", f"character #x{err.character:04x}", "printable text (well-formed YAML)"
        ) from None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "document"
        problem = getattr(err, "problem", None) or "syntax error"
        tag = _UNSAFE_TAG.search(problem)
        if tag:
            shown = f"tag !!{tag.group(1)}" if tag.group(1) is not None else f"tag !{tag.group(2)}"
            raise TopologyError(file, where, shown, "plain YAML data (no tags that build objects)") from None
        raise TopologyError(file, where, problem, "well-formed YAML") from None
    except ValueError:  # int() refuses literals of more than sys.get_int_max_str_digits() digits
        raise TopologyError(file, "document", "an integer literal with thousands of digits", "numbers within bounds") from None
    except RecursionError:
        raise TopologyError(file, "document", "nesting too deep to read", "a scenario nested a few levels deep") from None
    return parse(data, file)


_UNSAFE_TAG = re.compile(r"tag 'tag:yaml\.org,2002:([^']*)'|tag '!([^']*)'")


@functools.cache
def _safe_loader() -> type:
    import yaml

    class SafeLoader(yaml.SafeLoader):
        """The safe loader, plus: a key given twice in one mapping is an error (usually a typo)."""

        def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
            seen: set[object] = set()
            for key_node, _ in node.value:
                if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                    key = self.construct_object(key_node)
                    if key in seen:
                        raise yaml.constructor.ConstructorError(
                            None, None, f"duplicate key {key!r}", key_node.start_mark
                        )
                    seen.add(key)
            return super().construct_mapping(node, deep=deep)

    return SafeLoader


def parse(data: object, file: str = "<topology>") -> Topology:
    """Validate a mapping as loaded from YAML."""
    if not isinstance(data, dict):
        raise TopologyError(file, "", _bounded(data), "a mapping at the top level")
    events = data.get("events", ())
    if events is None:
        events = ()
    if not isinstance(events, list | tuple):
        raise TopologyError(file, "events", _bounded(events), "a list of events")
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
        raise TopologyError(file, key, _bounded(raw), "a mapping with step and one of fail/recover/abort/divert")
    kinds = [k for k in _EVENT_KINDS if k in raw]
    if len(kinds) != 1:
        raise TopologyError(file, key, sorted(map(str, raw)), "exactly one of fail, recover, abort, divert")
    try:
        return _EVENT_KINDS[kinds[0]].model_validate(raw)  # type: ignore[return-value]
    except ValidationError as err:
        raise _topology_error(file, err, prefix=key) from None


def _topology_error(file: str, err: ValidationError, prefix: str = "") -> TopologyError:
    first = err.errors()[0]
    kind = first["type"]
    loc = list(first["loc"])
    # Unions (e.g. ``int | None``) add the member type to the location; drop it.
    if len(loc) > 1 and loc[-1] in _UNION_MEMBERS:
        loc.pop()
    loc = [p for p in loc if p not in _UNION_MEMBERS]
    key = prefix
    for i, part in enumerate(loc):
        if isinstance(part, int) and not (kind == "invalid_key" and i == len(loc) - 1):
            key += f"[{part}]"  # a list index (a mapping key that is a number is not one)
        else:
            key += ("." if key else "") + ("from" if part == "from_" else str(part))
    ctx = first.get("ctx") or {}
    first = {**first, "input": _bounded(first.get("input"))}
    if kind == "invalid_key":
        return TopologyError(file, key, loc[-1] if loc else None, "a key that is a string")
    if kind in {"tuple_type", "list_type"}:
        return TopologyError(file, key, first["input"], "a list")
    if kind in {"model_type", "model_attributes_type", "dict_type"}:
        return TopologyError(file, key, first["input"], "a mapping")
    if kind == "too_short":
        least = ctx.get("min_length")
        return TopologyError(file, key, first["input"], "a non-empty list" if least == 1 else f"a list of at least {least} items")
    if kind == "too_long":
        return TopologyError(file, key, first["input"], f"a list of at most {ctx.get('max_length')} items")
    if kind == "missing":
        return TopologyError(file, key, None, "this required key to be present")
    if kind == "extra_forbidden":
        return TopologyError(file, key, first["input"], "no such key (unknown keys are not allowed)")
    if kind == "string_pattern_mismatch":
        return TopologyError(file, key, first["input"], f"a name matching {NAME_PATTERN}")
    return TopologyError(file, key, first["input"], _expected(first["msg"]))


_UNION_MEMBERS = {"int", "float", "str", "none", "tuple[int,int]", "tuple[int, int]", "constrained-int"}


class _Shown:
    """Stands for a value too big to show (a YAML alias bomb): its repr is a bounded excerpt."""

    def __init__(self, value: object) -> None:
        self.text = _REPR.repr(value)

    def __repr__(self) -> str:
        return self.text


_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxdict, _REPR.maxstring, _REPR.maxother = 3, 8, 8, 40, 40


def _bounded(value: object, budget: int = 1000) -> object:
    """``value`` itself if it is small enough to print, else a bounded stand-in for it."""
    stack, seen = [value], 0
    while stack:
        item = stack.pop()
        seen += 1
        if seen > budget:
            return _Shown(value)
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list | tuple | set):
            stack.extend(item)
    return value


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
    return bool(_NAME_RE.fullmatch(name))  # match() would accept a trailing newline
