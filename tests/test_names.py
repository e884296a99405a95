"""Names that are words elsewhere work everywhere (issue 13, item 5).

A clingo keyword (``not``), the emulator's own processes (``broker``, ``clock``), the air's
namespace (``air``) and names that are no ASP constant (``u-1``) are all valid topology
names: the ASP side quotes what clingo would not read as a constant, and the emulator's own
logs, handles and namespaces start with ``@``, which no radio name can.
"""

from __future__ import annotations

import json
from pathlib import Path

import clingo
import pytest
from emulator_helpers import namespaces_left, netns_or_skip
from hypothesis import given
from hypothesis import strategies as st

from agent import facts as F
from agent.simulator import simulate
from testbed import constants
from testbed.model import topology
from testbed.run import mission

SCENARIO = Path(__file__).resolve().parent / "data" / "good" / "reserved-names.yaml"


@given(st.from_regex(constants.NAME_RE, fullmatch=True) | st.sampled_from(sorted(F.KEYWORDS)))
def test_every_valid_name_is_one_asp_term_that_reads_back(name):
    sym = clingo.parse_term(f"f({F.term(name)})")
    assert F.name_of(sym.arguments[0]) == name


def test_a_keyword_name_grounds_in_a_rule():
    ctl = clingo.Control(["--warn=none"])
    ctl.add("base", [], f"p({F.term('not')}). q(X) :- p(X), not r(X).")
    ctl.ground([("base", [])])
    with ctl.solve(yield_=True) as h:
        model = next(iter(h))
        assert [F.name_of(s.arguments[0]) for s in model.symbols(atoms=True) if s.name == "q"] == ["not"]


def test_reserved_names_plan_and_simulate():
    topo = topology.load(SCENARIO)
    result = simulate(topo)
    assert not result.failed
    assert set(result.targets) == {"at", "u-1"}
    assert {e["event"] for e in result.logs["clock"]} >= {"obs", "action"}


@pytest.mark.slow
def test_reserved_names_run_in_the_emulator(tmp_path):
    netns_or_skip()
    run = tmp_path / "run"
    results = mission.run(SCENARIO, "aware", "netns", run)
    assert not results["failed"], results.get("error")
    nodes = run / "nodes"
    # The relay called broker and the UAV called clock have logs of their own, beside the
    # emulator's broker and step clock.
    roles = {json.loads(line).get("role") for line in (nodes / "broker.jsonl").read_text().splitlines()}
    assert "relay" in roles and "broker" not in roles
    assert json.loads((nodes / f"{constants.BROKER}.jsonl").read_text().splitlines()[0])["role"] == "broker"
    clock = [json.loads(line) for line in (nodes / "clock.jsonl").read_text().splitlines()]
    assert {e["node"] for e in clock} == {"clock"} and any(e["event"] == "action" for e in clock)
    assert any(json.loads(line)["node"] == "air" for line in (nodes / "air.jsonl").read_text().splitlines())
    assert (run / "images" / "not" / "at.png").is_file()
    assert namespaces_left(run) == set()
