"""The user's documents agree with the code: the scenario format names every key of the
model, and its example is itself a valid scenario."""

from __future__ import annotations

import re
import typing
from pathlib import Path

import msgspec
import yaml

from testbed.model import topology as model
from testbed.model.topology import Topology, parse

DOCS = Path(__file__).resolve().parent.parent / "docs"
FORMAT = DOCS / "scenario-format.md"


def _example() -> dict:
    blocks = re.findall(r"```yaml\n(.*?)```", FORMAT.read_text(), re.S)
    assert len(blocks) == 1, "docs/scenario-format.md holds exactly one complete example"
    return yaml.safe_load(blocks[0])


def _struct_of(annotation: object) -> type | None:
    """The msgspec Struct inside a field's annotation (through Annotated, Optional, tuple)."""
    if isinstance(annotation, type) and issubclass(annotation, msgspec.Struct):
        return annotation
    for arg in typing.get_args(annotation):
        found = _struct_of(arg)
        if found is not None:
            return found
    return None


def _missing(struct: type, data: object, path: str) -> list[str]:
    items = data if isinstance(data, list) else [data]
    missing = []
    hints = typing.get_type_hints(struct, include_extras=True)
    for field in msgspec.structs.fields(struct):
        present = [item for item in items if isinstance(item, dict) and field.encode_name in item]
        if not present:
            missing.append(f"{path}{field.encode_name}")
            continue
        inner = _struct_of(hints[field.name])
        if inner is not None:
            values = [item[field.encode_name] for item in present]
            flat = [v for value in values for v in (value if isinstance(value, list) else [value])]
            missing += _missing(inner, flat, f"{path}{field.encode_name}.")
    return missing


def test_the_format_example_is_a_valid_scenario():
    topo = parse(_example(), "docs/scenario-format.md")
    assert isinstance(topo, Topology)
    assert {type(ev) for ev in topo.events} == {model.FailEvent, model.RecoverEvent, model.AbortEvent, model.DivertEvent,
                                               model.RestartEvent}


def test_the_format_example_uses_every_key_of_the_model():
    example = _example()
    missing = _missing(Topology, example, "")
    events = example["events"]
    for kind in (model.FailEvent, model.RecoverEvent, model.AbortEvent, model.DivertEvent):
        missing += _missing(kind, [e for e in events if set(e) >= {f.encode_name for f in msgspec.structs.fields(kind)}],
                            f"events[{kind.__name__}].")
    assert missing == [], f"keys of the model not shown in docs/scenario-format.md: {missing}"


def test_the_checker_notices_a_missing_key():
    example = _example()
    del example["radio"]["queue_kb"]
    assert _missing(Topology, example, "") == ["radio.queue_kb"]
