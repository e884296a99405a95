"""The scenario model: a topology YAML file, validated into a frozen, typed value.

Pure: no sockets, no processes. ``load(path)`` is the only entry point most code needs;
``parse(data, file)`` validates an already-loaded mapping (tests use it). Every error is a
:class:`~testbed.errors.TopologyError` naming the file, the key path, the bad value and what
was expected. The format is specified in ``docs/scenario-format.md``; defaults live here.
"""

from __future__ import annotations

import functools
import math
import re
import reprlib
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta, field

from testbed import constants
from testbed.errors import TopologyError

NAME_PATTERN = constants.NAME_PATTERN
_NAME_RE = constants.NAME_RE
MAX_WAYPOINTS = 40_000  # beyond this the ASP ground programs stop being practical
MAX_STEPS = 1000

# Conversion is strict: an int is never a string or a boolean, an int field refuses 4.0, a
# float field takes ints. Every float field has both bounds, which also refuse inf and nan.
Name = Annotated[str, Meta(pattern=_NAME_RE.pattern)]
Pos = tuple[int, int]
Step = Annotated[int, Meta(ge=0, le=MAX_STEPS)]


class _Model(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Frozen, typed, hashable, picklable; each subclass is ``kw_only`` (msgspec does not
    inherit it). msgspec rather than pydantic: every node process holds the run's topology,
    and pydantic cost each of them 4.9 MB of RSS (100 radios, ``scripts/bench_broker.py``)."""


class MapSpec(_Model, kw_only=True):
    width: Annotated[int, Meta(ge=1, le=10_000)]
    height: Annotated[int, Meta(ge=1, le=10_000)]
    spacing: Annotated[int, Meta(ge=1, le=10_000)] = 1
    moves: Literal[4, 8] = 4
    blocked: tuple[Pos, ...] = ()


class RadioSpec(_Model, kw_only=True):
    range: Annotated[float, Meta(gt=0, le=100_000)]
    bandwidth_kbps: Annotated[float, Meta(gt=0, le=1_000_000)] = 512.0
    delay_ms: Annotated[float, Meta(ge=0, le=10_000)] = 5.0
    loss: Annotated[float, Meta(ge=0, le=1)] = 0.0
    loss_edge: Annotated[float, Meta(ge=0, le=1)] = 0.0
    queue_kb: Annotated[float, Meta(gt=0, le=1_000_000)] = 256.0


class NodeSpec(_Model, kw_only=True):
    name: Name
    pos: Pos


class UavSpec(_Model, kw_only=True):
    name: Name
    start: Pos | None = None


class TargetSpec(_Model, kw_only=True):
    name: Name
    pos: Pos


class ImagesSpec(_Model, kw_only=True):
    size_kb: Annotated[float, Meta(gt=0, le=100_000)] = 48.0


class ClockSpec(_Model, kw_only=True):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    step_seconds: Annotated[float, Meta(gt=0, le=3600)] = 5.0
    time_scale: Annotated[float, Meta(gt=0, le=10_000)] = 10.0
    max_steps: Annotated[int, Meta(ge=1, le=MAX_STEPS)] = 60


class RoutingSpec(_Model, kw_only=True):
    hello_interval: Annotated[float, Meta(gt=0, le=3600)] = 0.2
    tc_interval: Annotated[float, Meta(gt=0, le=3600)] = 0.4
    hold_factor: Annotated[int, Meta(ge=1, le=100)] = 3


class FailEvent(_Model, kw_only=True):
    step: Step
    fail: Annotated[tuple[Name, ...], Meta(min_length=1)]


class RecoverEvent(_Model, kw_only=True):
    step: Step
    recover: Annotated[tuple[Name, ...], Meta(min_length=1)]


class AbortEvent(_Model, kw_only=True):
    step: Step
    abort: Name


class DivertEvent(_Model, kw_only=True):
    step: Step
    divert: Name
    to: Pos


class RestartEvent(_Model, kw_only=True):
    """The UAV's node process is killed and started again, empty, at the start of ``step``."""

    step: Annotated[int, Meta(ge=1, le=MAX_STEPS)]  # step 0 is the launch: nothing to restart yet
    restart: Name


Event = FailEvent | RecoverEvent | AbortEvent | DivertEvent | RestartEvent
_EVENT_KINDS: dict[str, type[_Model]] = {
    "fail": FailEvent,
    "recover": RecoverEvent,
    "abort": AbortEvent,
    "divert": DivertEvent,
    "restart": RestartEvent,
}


class TrafficSpec(_Model, kw_only=True):
    name: Name
    from_: Name = field(name="from")  # `from` in the file; `from_` there is an unknown key
    to: Name
    kbps: Annotated[float, Meta(gt=0, le=1_000_000)]
    start_step: Step = 0
    stop_step: Step | None = None


class MiddlewareSpec(_Model, kw_only=True):
    mission_aware: bool = True


class PlannerSpec(_Model, kw_only=True):
    horizon: Annotated[int, Meta(ge=1, le=MAX_STEPS)] | None = None
    time_limit_s: Annotated[float, Meta(gt=0, le=86_400)] = 30.0
    # capacity: a picture takes time on a link (testbed.model.capacity); instant: the paper's
    # model, contact is delivery
    network: Literal["capacity", "instant"] = "capacity"


class Topology(_Model, kw_only=True):
    """A validated scenario. Use :func:`load`; the properties give the derived views."""

    name: Name
    description: str = ""
    seed: Annotated[int, Meta(ge=0, le=2**32 - 1)] = 0
    map: MapSpec
    radio: RadioSpec
    home: NodeSpec
    relays: tuple[NodeSpec, ...] = ()
    uavs: Annotated[tuple[UavSpec, ...], Meta(min_length=1)]
    targets: Annotated[tuple[TargetSpec, ...], Meta(min_length=1)]
    images: ImagesSpec = field(default_factory=ImagesSpec)
    clock: ClockSpec = field(default_factory=ClockSpec)
    routing: RoutingSpec = field(default_factory=RoutingSpec)
    events: tuple[Any, ...] = ()  # each an Event; validated per kind in parse()
    traffic: tuple[TrafficSpec, ...] = ()
    middleware: MiddlewareSpec = field(default_factory=MiddlewareSpec)
    planner: PlannerSpec = field(default_factory=PlannerSpec)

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
    from testbed.files import NotRegularFile, read_bounded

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
    body = {**data, "events": ()}
    try:
        topo = msgspec.convert(body, Topology)
    except msgspec.ValidationError as err:
        raise _topology_error(file, err, body, Topology) from None
    topo = msgspec.structs.replace(topo, events=parsed_events)
    _check_semantics(file, topo)
    return topo


def _parse_event(file: str, index: int, raw: object) -> Event:
    key = f"events[{index}]"
    if not isinstance(raw, dict):
        raise TopologyError(file, key, _bounded(raw), "a mapping with step and one of fail/recover/abort/divert/restart")
    kinds = [k for k in _EVENT_KINDS if k in raw]
    if len(kinds) != 1:
        raise TopologyError(file, key, sorted(map(str, raw)), "exactly one of fail, recover, abort, divert, restart")
    kind = _EVENT_KINDS[kinds[0]]
    try:
        return msgspec.convert(raw, kind)  # type: ignore[return-value]
    except msgspec.ValidationError as err:
        raise _topology_error(file, err, raw, kind, prefix=key) from None


# msgspec reports the first problem as one sentence ending in the JSON path of the value.
_AT = re.compile(r"^(?P<what>.*?)(?: - at `(?P<where>\$[^`]*)`)?$", re.S)
_PATH_PART = re.compile(r"\.([^.\[]+)|\[(\d+)\]")
_TYPE_NAMES = {"int": "a valid integer", "float": "a valid number", "bool": "a valid boolean",
               "str": "a valid string", "array": "a list", "object": "a mapping", "null": "null"}
_BOUNDS = {">=": "greater than or equal to", ">": "greater than", "<=": "less than or equal to", "<": "less than"}


def _topology_error(
    file: str, err: msgspec.ValidationError, data: object, model: type, prefix: str = ""
) -> TopologyError:
    """Our one-line error for msgspec's: the key path as the file spells it, the value found
    there in the file, and what was expected, in words."""
    match = _AT.match(str(err))
    assert match is not None  # the pattern matches any text
    what, where = match["what"], match["where"] or "$"
    if what.startswith("Expected `str` - at `key` in"):  # "... - at `key` in `$.map`"
        where = what.rsplit("`", 2)[-2]
        what = "key"
    parts: list[str | int] = [int(i) if i else name for name, i in _PATH_PART.findall(where[1:])]
    value = _value_at(data, parts)

    def error(extra: list[str | int], shown: object, expected: str) -> TopologyError:
        key = prefix
        for part in [*parts, *extra]:
            if isinstance(part, int):
                key += f"[{part}]"
            elif part.isprintable() and part.strip() == part and part and "." not in part:
                key += ("." if key else "") + part
            else:  # a key the path could not show plainly (empty, dots, spaces, newlines)
                key += f"[{part!r}]"
        return TopologyError(file, key, _bounded(shown), expected)

    if what == "key":
        bad = next((k for k in value if not isinstance(k, str)), None) if isinstance(value, dict) else None
        return error([str(bad)], bad, "a key that is a string")
    if missing := re.fullmatch(r"Object missing required field `(.*)`", what):
        return error([missing[1]], None, "this required key to be present")
    if unknown := re.fullmatch(r"Object contains unknown field `(.*)`", what, re.S):
        name = unknown[1]
        shown = value.get(name) if isinstance(value, dict) else None
        return error([name], shown, "no such key (unknown keys are not allowed)")
    if what.startswith("Invalid enum value"):
        allowed = _literal_values(model, parts)
        return error([], value, " or ".join(map(repr, allowed)))
    if "matching regex" in what:
        return error([], value, f"a name matching {NAME_PATTERN}")
    if length := re.fullmatch(r"Expected `array` of length (>=|<=)? ?(\d+)(?:, got \d+)?", what):
        op, n = length[1], int(length[2])
        if op == ">=":
            return error([], value, "a non-empty list" if n == 1 else f"a list of at least {n} items")
        return error([], value, f"a list of at most {n} items" if op == "<=" else f"a list of {n} items")
    if bound := re.fullmatch(r"Expected `\w+` (>=|>|<=|<) (\S+)", what):
        if isinstance(value, float) and not math.isfinite(value):
            return error([], value, "a finite number")
        limit = float(bound[2])
        shown_limit = int(limit) if limit.is_integer() else limit
        return error([], value, f"{_BOUNDS[bound[1]]} {shown_limit}")
    if types := re.fullmatch(r"Expected `([^`]*)`, got `[^`]*`", what):
        return error([], value, " or ".join(_TYPE_NAMES.get(t, t) for t in types[1].split(" | ")))
    return error([], value, what[:1].lower() + what[1:])


def _value_at(data: object, parts: list[str | int]) -> object:
    """The value at a msgspec path in the loaded YAML (None where there is none)."""
    for part in parts:
        if isinstance(part, int) and isinstance(data, list | tuple) and part < len(data):
            data = data[part]
        elif isinstance(part, str) and isinstance(data, dict):
            data = data.get(part)
        else:
            return None
    return data


def _literal_values(model: type, parts: list[str | int]) -> tuple[object, ...]:
    """The values a ``Literal`` field at this path allows (msgspec names only the bad one)."""
    from msgspec import inspect

    info: Any = inspect.type_info(model)
    for part in parts:
        while isinstance(info, inspect.UnionType):  # ``X | None``: the member that is not None
            info = next(t for t in info.types if not isinstance(t, inspect.NoneType))
        if isinstance(part, str):
            info = next(f.type for f in info.fields if f.encode_name == part)
        else:
            info = info.item_type if isinstance(info, inspect.VarTupleType) else info.item_types[part]
    return tuple(info.values) if isinstance(info, inspect.LiteralType) else ()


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
        elif isinstance(ev, RestartEvent):
            if ev.restart not in uavs:
                raise TopologyError(file, f"{key}.restart", ev.restart, "the name of a UAV")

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
