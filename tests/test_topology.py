"""The scenario loader on valid files: every default of topology-format.md, round trips, views."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest
import yaml

from testbed.errors import TopologyError
from testbed.model import topology
from testbed.model.topology import (
    AbortEvent,
    DivertEvent,
    FailEvent,
    RecoverEvent,
    Topology,
    is_valid_name,
    load,
    parse,
)

GOOD = Path(__file__).resolve().parent / "data" / "good"


@pytest.fixture(scope="module")
def minimal() -> Topology:
    return load(GOOD / "minimal.yaml")


@pytest.fixture(scope="module")
def full() -> Topology:
    return load(GOOD / "full.yaml")


# Every "(default ...)" of topology-format.md, as (attribute path, default value).
DEFAULTS = [
    ("description", ""),
    ("seed", 0),
    ("map.spacing", 1),
    ("map.moves", 4),
    ("map.blocked", ()),
    ("radio.bandwidth_kbps", 512.0),
    ("radio.delay_ms", 5.0),
    ("radio.loss", 0.0),
    ("radio.loss_edge", 0.0),
    ("radio.queue_kb", 256.0),
    ("relays", ()),
    ("images.size_kb", 48.0),
    ("clock.mode", "lockstep"),
    ("clock.step_seconds", 5.0),
    ("clock.time_scale", 10.0),
    ("clock.max_steps", 60),
    ("routing.hello_interval", 0.2),
    ("routing.tc_interval", 0.4),
    ("routing.hold_factor", 3),
    ("events", ()),
    ("traffic", ()),
    ("middleware.mission_aware", True),
    ("planner.time_limit_s", 30.0),
]


def _get(obj: object, path: str) -> object:
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize(("path", "default"), DEFAULTS, ids=[p for p, _ in DEFAULTS])
def test_default(minimal, full, path, default):
    value = _get(minimal, path)
    assert value == default
    assert type(value) is type(default)  # floats stay floats, ints stay ints
    assert _get(full, path) != default, "full.yaml sets every key to a non-default value"


def test_default_types_are_exact(minimal):
    # Numbers documented as floats are floats even when given as ints, and ints stay ints.
    assert type(minimal.radio.range) is float and minimal.radio.range == 3.0
    assert type(minimal.radio.bandwidth_kbps) is float
    assert type(minimal.clock.max_steps) is int
    assert type(minimal.map.moves) is int


def test_uav_start_defaults_to_home(minimal, full):
    assert minimal.uavs[0].start is None
    assert minimal.uav_starts == {"u1": (0, 0)}
    assert full.uav_starts == {"u1": (0, 0), "u2": (2, 0)}


def test_planner_horizon_defaults_to_max_steps(minimal, full):
    assert minimal.planner.horizon is None
    assert minimal.horizon == 60
    shorter = parse({**_minimal_dict(), "clock": {"max_steps": 17}})
    assert shorter.horizon == 17
    assert full.horizon == 40


def test_traffic_step_defaults():
    topo = parse({**_minimal_dict(), "traffic": [{"name": "v", "from": "u1", "to": "base", "kbps": 3}]})
    (flow,) = topo.traffic
    assert (flow.start_step, flow.stop_step) == (0, None)
    assert (flow.from_, flow.to, flow.kbps) == ("u1", "base", 3.0)


def test_events_default_when_null():
    assert parse({**_minimal_dict(), "events": None}).events == ()


def _minimal_dict() -> dict:
    return yaml.safe_load((GOOD / "minimal.yaml").read_text())


def test_full_file_round_trips(full):
    data = yaml.safe_load((GOOD / "full.yaml").read_text())
    assert full.name == data["name"]
    assert full.description == data["description"]
    assert full.map.blocked == ((10, 10), (12, 10))
    assert msgspec.structs.asdict(full.radio) == {k: float(v) for k, v in data["radio"].items()}
    assert full.home.pos == (0, 0)
    assert [(r.name, r.pos) for r in full.relays] == [(r["name"], tuple(r["pos"])) for r in data["relays"]]
    assert msgspec.structs.asdict(full.clock) == {**data["clock"], "time_scale": 4.0}
    assert msgspec.structs.asdict(full.routing) == data["routing"]
    assert full.middleware.mission_aware is False
    assert [type(e) for e in full.events] == [FailEvent, RecoverEvent, AbortEvent, DivertEvent]
    assert full.events[0].fail == ("r2", "r3")
    assert full.events[3].to == (6, 6)
    assert [msgspec.to_builtins(f) for f in full.traffic] == [
        {"name": "video", "from": "r3", "to": "base", "kbps": 100.0, "start_step": 3, "stop_step": 40},
        {"name": "telemetry", "from": "u1", "to": "r1", "kbps": 8.0, "start_step": 0, "stop_step": None},
    ]
    assert msgspec.structs.asdict(full.planner) == {"horizon": 40, "time_limit_s": 12.5, "network": "instant"}


def test_derived_views(full):
    assert full.radios == ("base", "r1", "r2", "r3", "u1", "u2")
    assert full.relay_names == ("r1", "r2", "r3")
    assert full.uav_names == ("u1", "u2")
    assert full.fixed_positions == {"base": (0, 0), "r1": (4, 2), "r2": (8, 4), "r3": (12, 6)}
    assert full.target_positions == {"t1": (16, 18), "t2": (20, 0), "t3": (0, 20)}


def test_model_is_frozen(full):
    with pytest.raises(Exception):
        full.name = "other"  # type: ignore[misc]
    with pytest.raises(Exception):
        full.map.width = 3  # type: ignore[misc]


def test_load_equals_parse_of_the_same_data():
    text = (GOOD / "full.yaml").read_text()
    assert load(GOOD / "full.yaml") == parse(yaml.safe_load(text), str(GOOD / "full.yaml"))


def test_error_fields(tmp_path):
    path = tmp_path / "s.yaml"
    data = _minimal_dict()
    data["radio"]["loss"] = 2
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(TopologyError) as exc:
        load(path)
    err = exc.value
    assert (err.file, err.key, err.value) == (str(path), "radio.loss", 2)
    assert str(err) == f"{path}: radio.loss: got 2, expected less than or equal to 1"


@pytest.mark.parametrize(
    ("name", "ok"),
    [("a", True), ("u1", True), ("a" * 32, True), ("r-1_x", True), ("a" * 33, False), ("A", False),
     ("1a", False), ("", False), ("a b", False), ("abc\n", False), ("a.b", False), ("_a", False)],
)
def test_is_valid_name(name, ok):
    assert is_valid_name(name) is ok
    assert (topology._NAME_RE.fullmatch(name) is not None) is ok
    data = _minimal_dict()
    data["name"] = name  # the loader checks the same pattern (msgspec searches with it)
    if ok:
        assert parse(data).name == name
    else:
        with pytest.raises(TopologyError, match="expected a name matching"):
            parse(data)
