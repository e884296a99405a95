"""Property tests of the loader: valid scenarios load and round-trip, single invalid mutations
are reported at their key path, and arbitrary input never raises anything but TopologyError."""

from __future__ import annotations

import copy
import math
import re
import tempfile
from pathlib import Path
from typing import Any

import msgspec
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from testbed.errors import TopologyError
from testbed.model.topology import NAME_PATTERN, Topology, load, parse

# Scenario generation costs ~10 ms an example; the budget of this file is a few seconds.
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_TAIL = "abcdefghijklmnopqrstuvwxyz0123456789_-"
# Names matching NAME_PATTERN (checked in test_name_strategy_matches_the_pattern); cheaper than from_regex.
names = st.builds(lambda head, tail: head + tail, st.sampled_from(_TAIL[:26]), st.text(_TAIL, max_size=31))


def finite(lo: float, hi: float, *, lo_open: bool = False) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, exclude_min=lo_open, allow_nan=False, allow_infinity=False)


def number(lo: float, hi: float, *, lo_open: bool = False) -> st.SearchStrategy[float | int]:
    ints = st.integers(math.floor(lo) + (1 if lo_open and float(lo).is_integer() else 0), math.floor(hi))
    return st.one_of(finite(lo, hi, lo_open=lo_open), ints.filter(lambda v: v > lo or not lo_open))


@st.composite
def scenarios(draw: st.DrawFn) -> dict[str, Any]:
    """A valid scenario as YAML would load it; optional keys are sometimes left out."""
    spacing = draw(st.integers(1, 4))
    width = spacing * draw(st.integers(0, 6)) + draw(st.integers(0, spacing - 1))
    height = spacing * draw(st.integers(0, 6)) + draw(st.integers(0, spacing - 1))
    width, height = max(width, 1), max(height, 1)
    lattice = [[x, y] for x in range(0, width + 1, spacing) for y in range(0, height + 1, spacing)]
    free_one = draw(st.sampled_from(lattice))
    others = [p for p in lattice if p != free_one]
    blocked = draw(st.lists(st.sampled_from(others), unique_by=tuple, max_size=4)) if others else []
    free = [p for p in lattice if p not in blocked]

    n_relays, n_uavs, n_targets = draw(st.integers(0, 3)), draw(st.integers(1, 3)), draw(st.integers(1, 3))
    all_names = draw(st.lists(names, min_size=2 + n_relays + n_uavs + n_targets, unique=True))
    scenario_name, home_name, *rest = all_names
    relay_names, rest = rest[:n_relays], rest[n_relays:]
    uav_names, target_names = rest[:n_uavs], rest[n_uavs : n_uavs + n_targets]
    point, free_point = st.sampled_from(lattice), st.sampled_from(free)

    data: dict[str, Any] = {"name": scenario_name}
    mapping: dict[str, Any] = {"width": width, "height": height}
    optional = st.booleans()
    if spacing != 1 or draw(optional):
        mapping["spacing"] = spacing
    if draw(optional):
        mapping["moves"] = draw(st.sampled_from([4, 8]))
    if blocked or draw(optional):
        mapping["blocked"] = blocked
    data["map"] = mapping
    radio: dict[str, Any] = {"range": draw(number(0, 100_000, lo_open=True))}
    for key, strategy in [
        ("bandwidth_kbps", number(0, 1_000_000, lo_open=True)),
        ("delay_ms", number(0, 10_000)),
        ("loss", finite(0, 1)),
        ("loss_edge", finite(0, 1)),
        ("queue_kb", number(0, 1_000_000, lo_open=True)),
    ]:
        if draw(optional):
            radio[key] = draw(strategy)
    data["radio"] = radio
    data["home"] = {"name": home_name, "pos": draw(free_point)}
    if relay_names or draw(optional):
        data["relays"] = [{"name": n, "pos": draw(point)} for n in relay_names]
    data["uavs"] = [{"name": n, **({"start": draw(free_point)} if draw(optional) else {})} for n in uav_names]
    data["targets"] = [{"name": n, "pos": draw(free_point)} for n in target_names]
    if draw(optional):
        data["seed"] = draw(st.integers(0, 2**32 - 1))
    if draw(optional):
        data["description"] = draw(st.text(max_size=40))
    if draw(optional):
        data["images"] = {"size_kb": draw(number(0, 100_000, lo_open=True))}
    max_steps = draw(st.integers(1, 1000))
    clock: dict[str, Any] = {"max_steps": max_steps}
    if draw(optional):
        clock["mode"] = draw(st.sampled_from(["lockstep", "realtime"]))
    if draw(optional):
        clock["step_seconds"] = draw(number(0, 3600, lo_open=True))
    if draw(optional):
        clock["time_scale"] = draw(number(0, 10_000, lo_open=True))
    data["clock"] = clock
    if draw(optional):
        data["routing"] = {
            "hello_interval": draw(number(0, 3600, lo_open=True)),
            "tc_interval": draw(number(0, 3600, lo_open=True)),
            "hold_factor": draw(st.integers(1, 100)),
        }
    radios = [home_name, *relay_names, *uav_names]
    step = st.integers(0, max_steps)
    event = st.one_of(
        st.fixed_dictionaries({"step": step, "fail": st.lists(st.sampled_from(radios), min_size=1, max_size=3)}),
        st.fixed_dictionaries({"step": step, "recover": st.lists(st.sampled_from(radios), min_size=1, max_size=3)}),
        st.fixed_dictionaries({"step": step, "abort": st.sampled_from(uav_names)}),
        st.fixed_dictionaries({"step": step, "divert": st.sampled_from(uav_names), "to": free_point}),
    )
    if draw(optional):
        data["events"] = draw(st.lists(event, max_size=4))
    if draw(optional):
        flows = []
        for flow_name in draw(st.lists(names, max_size=3, unique=True)):
            src, dst = draw(st.lists(st.sampled_from(radios), min_size=2, max_size=2, unique=True))
            flow = {"name": flow_name, "from": src, "to": dst, "kbps": draw(number(0, 1_000_000, lo_open=True))}
            start = draw(st.integers(0, 999))
            if draw(optional):
                flow["start_step"] = start
            if draw(optional):
                flow["stop_step"] = draw(st.integers(flow.get("start_step", 0) + 1, 1000))
            flows.append(flow)
        data["traffic"] = flows
    if draw(optional):
        data["middleware"] = {"mission_aware": draw(st.booleans())}
    if draw(optional):
        data["planner"] = {"horizon": draw(st.integers(1, max_steps)), "time_limit_s": draw(number(0, 86_400, lo_open=True))}
    return data


@SETTINGS
@given(names)
def test_name_strategy_matches_the_pattern(name):
    assert re.fullmatch(NAME_PATTERN, name)


def assert_matches(model: object, given: object, where: str = "") -> None:
    """Every value given in the input is the model's value (lists become tuples)."""
    if isinstance(given, dict):
        for key, value in given.items():
            assert_matches(getattr(model, "from_" if key == "from" else key), value, f"{where}.{key}")
    elif isinstance(given, list):
        assert isinstance(model, tuple) and len(model) == len(given), where
        for i, (m, g) in enumerate(zip(model, given)):
            assert_matches(m, g, f"{where}[{i}]")
    else:
        assert model == given and (type(model) is type(given) or type(model) is float), where


@SETTINGS
@given(scenarios())
def test_valid_scenarios_load_and_round_trip(data):
    topo = parse(copy.deepcopy(data), "gen.yaml")
    assert_matches(topo, data)
    # ... through YAML text and a file too, and the model is a pure function of the input.
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gen.yaml"
        path.write_text(yaml.safe_dump(data, allow_unicode=True), encoding="utf-8")
        assert load(path) == topo
    assert parse(msgspec.to_builtins(msgspec.convert(topo, Topology))) == topo


# -- single invalid mutations: (where, how to get a bad value) -----------------------------------
def _not_a_name() -> st.SearchStrategy[object]:
    bad_text = st.text(max_size=40).filter(lambda s: not re.fullmatch(NAME_PATTERN, s))
    return st.one_of(bad_text, st.integers(), st.booleans(), st.none(), st.lists(names, max_size=2))


def _wrong_type_number() -> st.SearchStrategy[object]:
    return st.one_of(st.text(max_size=10), st.booleans(), st.none(), st.lists(st.integers(), max_size=2),
                     st.dictionaries(names, st.integers(), max_size=2))


def _bad_int(lo: int, hi: int) -> st.SearchStrategy[object]:
    return st.one_of(st.integers(max_value=lo - 1), st.integers(min_value=hi + 1), _wrong_type_number(),
                     st.floats(allow_nan=False).filter(lambda f: not f.is_integer() or True))


def _bad_number(lo: float, hi: float, *, lo_open: bool) -> st.SearchStrategy[object]:
    below = st.floats(max_value=lo, exclude_max=not lo_open, allow_nan=False)
    above = st.floats(min_value=hi, exclude_min=True)
    return st.one_of(below, above, st.just(math.nan), st.integers(min_value=int(hi) + 1),
                     st.integers(max_value=int(lo) - (0 if lo_open else 1)), _wrong_type_number())


def _bad_pos() -> st.SearchStrategy[object]:
    coord = st.integers(-10**6, 10**6)
    return st.one_of(
        st.tuples(st.integers(max_value=-1), coord).map(list),  # off the map
        st.tuples(coord, st.integers(min_value=10_001)).map(list),
        st.lists(coord, max_size=1), st.lists(coord, min_size=3, max_size=4),  # not [x, y]
        st.tuples(st.floats(allow_nan=False).filter(lambda f: not f.is_integer()), coord).map(list),
        _wrong_type_number().filter(lambda v: not isinstance(v, list)),
    )


MUTATIONS: list[tuple[str, st.SearchStrategy[object]]] = [
    ("name", _not_a_name()),
    ("seed", _bad_int(0, 2**32 - 1)),
    ("description", st.one_of(st.integers(), st.booleans(), st.lists(st.text(max_size=3), min_size=1))),
    ("map.width", _bad_int(1, 10_000)),
    ("map.height", _bad_int(1, 10_000)),
    ("map.spacing", _bad_int(1, 10_000)),
    ("map.moves", st.one_of(st.integers().filter(lambda v: v not in (4, 8)), st.just(4.0), st.just("8"), st.booleans())),
    ("radio.range", _bad_number(0, 100_000, lo_open=True)),
    ("radio.loss", _bad_number(0, 1, lo_open=False)),
    ("radio.loss_edge", _bad_number(0, 1, lo_open=False)),
    ("radio.bandwidth_kbps", _bad_number(0, 1_000_000, lo_open=True)),
    ("radio.delay_ms", _bad_number(0, 10_000, lo_open=False)),
    ("clock.max_steps", _bad_int(1, 1000)),
    ("clock.step_seconds", _bad_number(0, 3600, lo_open=True)),
    ("clock.mode", st.text(max_size=10).filter(lambda s: s not in ("lockstep", "realtime"))),
    ("home.name", _not_a_name()),
    ("uavs[0].name", _not_a_name()),
    ("targets[0].name", _not_a_name()),
    ("home.pos", _bad_pos()),
    ("targets[0].pos", _bad_pos()),
    ("uavs[0].start", _bad_pos().filter(lambda v: v is not None)),  # start: null means "at home"
    ("middleware.mission_aware", st.one_of(st.sampled_from([0, 1, "yes", "no", "true", 1.0]), st.integers(),
                                           st.text(max_size=5), st.none(), st.floats())),
    ("planner.horizon", st.one_of(st.integers(max_value=0), st.integers(min_value=1001), st.booleans(), st.text())),
]


def _set(data: dict[str, Any], path: str, value: object) -> None:
    parts = path.replace("[", ".").replace("]", "").split(".")
    node: Any = data
    for part in parts[:-1]:
        node = node[int(part)] if part.isdigit() else node.setdefault(part, {})
    node[parts[-1]] = value


@pytest.mark.parametrize("index", range(len(MUTATIONS)), ids=[path for path, _ in MUTATIONS])
def test_single_invalid_value_is_reported_at_its_key(index):
    path, bad_values = MUTATIONS[index]

    @settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(scenarios(), bad_values)
    def check(data, bad):
        _check_mutation(data, path, bad)

    check()


def _check_mutation(data: dict[str, Any], path: str, bad: object) -> None:
    _set(data, path, bad)
    try:
        parse(data, "gen.yaml")
    except TopologyError as err:
        # The value's own path, or a path inside it (a bad coordinate: home.pos[0]).
        assert err.key == path or err.key.startswith(path + "["), (err.key, path, bad)
        assert f"gen.yaml: {err.key}: got " in str(err)
        assert "\n" not in str(err)
    else:
        raise AssertionError(f"{path} = {bad!r} was accepted")


@SETTINGS
@given(scenarios(), names, st.sampled_from(["", "map", "radio", "home", "clock", "uavs[0]", "targets[0]"]))
def test_unknown_key_is_reported_at_its_path(data, key, section):
    known = {"": data, "map": data["map"], "radio": data["radio"], "home": data["home"], "clock": data["clock"],
             "uavs[0]": data["uavs"][0], "targets[0]": data["targets"][0]}[section]
    allowed = set(Topology.__struct_encode_fields__) | {
        "start", "pos", "width", "height", "spacing", "moves", "blocked", "range", "bandwidth_kbps", "delay_ms",
        "loss", "loss_edge", "queue_kb", "mode", "step_seconds", "time_scale", "max_steps"}
    if key in allowed:
        key += "_x"
    known[key] = 1
    path = f"{section}.{key}" if section else key
    try:
        parse(data, "gen.yaml")
    except TopologyError as err:
        assert err.key == path
        assert "unknown keys are not allowed" in str(err)
    else:
        raise AssertionError(f"unknown key {path} was accepted")


@settings(SETTINGS, max_examples=15)
@given(scenarios(), st.integers(1, 50))
def test_event_after_max_steps_is_reported(data, beyond):
    events = data.setdefault("events", [])
    max_steps = data["clock"]["max_steps"]
    events.append({"step": min(max_steps + beyond, 1000) if max_steps < 1000 else 1000, "fail": [data["home"]["name"]]})
    index = len(events) - 1
    if events[index]["step"] <= max_steps:
        return  # max_steps is already at the bound of the format
    try:
        parse(data, "gen.yaml")
    except TopologyError as err:
        assert err.key == f"events[{index}].step"
    else:
        raise AssertionError("an event after max_steps was accepted")


# -- fuzzing: nothing but TopologyError, ever ---------------------------------------------------
KEYS = sorted({*Topology.__struct_encode_fields__, "width", "height", "spacing", "moves", "blocked", "range", "loss", "pos",
               "start", "step", "fail", "recover", "abort", "divert", "to", "from", "kbps", "horizon", "mode",
               "max_steps", "mission_aware", "size_kb", "stop_step", "start_step"})
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-(10**40), 10**40), st.floats(), st.text(max_size=12),
    st.sampled_from(["u1", "base", "r1", "t1", "lockstep"]),
)
keys = st.one_of(st.sampled_from(KEYS), st.text(max_size=8), st.integers(-3, 3), st.none(), st.booleans(), st.floats())
junk = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(keys, inner, max_size=5)),
    max_leaves=25,
)


def _parses_or_topology_error(data: object) -> None:
    try:
        result = parse(data, "fuzz.yaml")
    except TopologyError as err:
        assert str(err).startswith("fuzz.yaml") and "\n" not in str(err)
    else:
        assert isinstance(result, Topology)


@FUZZ
@given(junk)
@example({"events": [{1: 2, "a": 3}]})  # sorted() of mixed key types once raised TypeError
@example({"name": "x", 3: 1})
@example({"\n": None})  # an unknown key with a newline once broke the one-line message
@example({"map": {"a.b": 1}})
def test_fuzz_parse_arbitrary_data(data):
    _parses_or_topology_error(data)


@SETTINGS
@given(scenarios(), st.lists(st.one_of(junk, st.dictionaries(keys, junk, max_size=4)), max_size=3),
       st.sampled_from(["events", "traffic", "relays", "uavs", "targets"]))
def test_fuzz_parse_list_sections(data, items, section):
    data[section] = items
    _parses_or_topology_error(data)


@SETTINGS
@given(scenarios(), st.data())
def test_fuzz_parse_valid_scenario_with_one_subtree_replaced(data, draw):
    # Descend a random path into the scenario and replace what is there with junk.
    node: Any = data
    while True:
        children = list(node.items()) if isinstance(node, dict) else list(enumerate(node))
        if not children:
            break
        key, child = draw.draw(st.sampled_from(children))
        if not isinstance(child, dict | list) or draw.draw(st.booleans()):
            node[key] = draw.draw(junk)
            break
        node = child
    _parses_or_topology_error(data)


@FUZZ
@given(st.one_of(st.binary(max_size=200), st.text(max_size=200).map(str.encode),
                 junk.map(lambda d: yaml.safe_dump(d).encode())))
def test_fuzz_load_arbitrary_bytes(raw):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzz.yaml"
        path.write_bytes(raw)
        try:
            load(path)
        except TopologyError as err:
            assert str(err).startswith(str(path)) and "\n" not in str(err)
