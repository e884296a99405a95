"""A UAV restarted mid-mission recovers its mission the way it got it before launch.

A ``restart`` event kills the UAV's node process (SIGKILL) at the start of its step and
starts a fresh one, empty; the harness briefs it again over the control channel (the mission
plan M, the step, where it is), its agent resumes with an empty history and carries on with
M. Its pictures survive on its storage. Pure parts (the event, late timers, counters and
sequence numbers of a restarted node, the agent's resumption) are tested alone; the whole
path in the emulator, in process and netns isolation, and a run whose briefings are lost
reports the UAVs without a plan (``results.json`` and the summary), never silently.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import psutil
import pytest
import yaml
from emulator_helpers import events, netns_or_skip, write_topology
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.commands.up import summary_table
from testbed.emu import protocol
from testbed.emu.timeline import Timeline
from testbed.errors import TopologyError
from testbed.model import topology, world
from testbed.net import origin
from testbed.net.routing import OlsrState
from testbed.report import compare, diagnoses
from testbed.run import mission, registry
from testbed.run.harness import Harness

TOPOLOGIES = Path(__file__).resolve().parent.parent / "topologies"
RESTARTS = [{"step": 5, "restart": "u2"}, {"step": 12, "restart": "u1"}]


@pytest.fixture(autouse=True)
def state(tmp_path, monkeypatch) -> Path:
    """A private index of live runs: these tests never see (or clean) other runs' records."""
    path = tmp_path / "state"
    monkeypatch.setenv(registry.STATE_ENV, str(path))
    return path


def exp2_with_restarts(path: Path) -> Path:
    """The paper's Example Instance 1 with u2 restarted at step 5 (on its way to its relay
    post) and u1 at step 12, holding t1's picture and about to photograph t3."""
    data = yaml.safe_load((TOPOLOGIES / "exp2-data-mule.yaml").read_text())
    data["name"], data["events"] = "exp2-restart", RESTARTS
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# -- the scenario format and the world model ------------------------------------------------
def _scenario(events_: list) -> dict:
    data = yaml.safe_load((TOPOLOGIES / "exp2-data-mule.yaml").read_text())
    data["events"] = events_
    return data


def test_a_restart_event_names_a_uav_after_launch():
    topo = topology.parse(_scenario([{"step": 3, "restart": "u1"}]), "t.yaml")
    assert topo.events == (topology.RestartEvent(step=3, restart="u1"),)
    with pytest.raises(TopologyError, match=r"events\[0\]\.restart: got 'r1', expected the name of a UAV"):
        topology.parse(_scenario([{"step": 3, "restart": "r1"}]), "t.yaml")
    with pytest.raises(TopologyError, match=r"events\[0\]\.step"):
        topology.parse(_scenario([{"step": 0, "restart": "u1"}]), "t.yaml")  # step 0 is the launch


def test_a_restart_changes_nothing_in_the_world():
    plain = topology.parse(_scenario([]), "t.yaml")
    restarted = topology.parse(_scenario(RESTARTS), "t.yaml")
    faults = world.Faults(restarted)
    applied = {s: faults.apply(s) for s in range(15)}
    assert applied[5] == [{"kind": "restart", "node": "u2"}] and applied[12] == [{"kind": "restart", "node": "u1"}]
    assert not faults.overridden("u1") and all(faults.up.values())
    paths = {"u1": [(0, 0), (3, 0), (6, 0)], "u2": [(0, 0), (0, 3), (0, 6)]}
    assert world.replay(restarted, paths) == world.replay(plain, paths)


# -- a restarted node's clock, counters and sequence numbers ----------------------------------
@settings(max_examples=200, deadline=None)
@given(first=st.integers(0, 10), interval=st.sampled_from([0.1, 0.2, 0.25, 0.4, 1.0]),
       start=st.floats(0.0, 50.0, allow_nan=False), span=st.floats(0.1, 5.0))
def test_a_timer_started_late_fires_on_the_grid_of_one_started_at_zero(first, interval, start, span):
    first_t = first * interval / 2
    whole, late = Timeline(), Timeline(start)
    fired: dict[str, list[float]] = {"whole": [], "late": []}
    whole.every(interval, lambda: fired["whole"].append(whole.now), first=first_t)
    late.every(interval, lambda: fired["late"].append(late.now), first=first_t)
    whole.run_until(start + span)
    late.run_until(start + span)
    # the same instants, bit for bit, from the restart on; none of those it missed
    assert fired["late"] == [t for t in fired["whole"] if t >= start]


def test_a_restarted_nodes_sealed_messages_are_fresh_to_receivers_that_saw_its_first_life():
    seed, pub = origin.new_keypair()
    seed2, pub2 = origin.new_keypair()
    keys = {1: pub, 2: pub2}
    receiver = origin.Sealer(2, seed2, keys)
    fresh = origin.Freshness(max_age_s=30.0)
    first = origin.Sealer(1, seed, keys)
    for i in range(5):
        receiver.open_from("x", b"c", 1, first.seal_to(2, b"c", b"m%d" % i, 2, float(i)), fresh, 2, float(i))
    again = origin.Sealer(1, seed, keys, first_counter=1 << origin.BOOT_SHIFT)  # boot 1: counters forgotten
    sealed = again.seal_to(2, b"c", b"after", 2, 6.0)
    assert receiver.open_from("x", b"c", 1, sealed, fresh, 2, 6.0).body == b"after"
    with pytest.raises(origin.AuthError):  # a replay of the new life is still a replay
        receiver.open_from("x", b"c", 1, sealed, fresh, 2, 6.5)
    naive = origin.Sealer(1, seed, keys)  # what a restart without a boot count would send
    with pytest.raises(origin.AuthError):
        receiver.open_from("x", b"c", 1, naive.seal_to(2, b"c", b"lost", 2, 7.0), fresh, 2, 7.0)


def _link(x: OlsrState, y: OlsrState, t: float) -> None:
    """x and y hear each other's HELLOs until each holds the other as a symmetric neighbour."""
    for _ in range(2):
        y.on_hello(x.me, x.make_hello(t), t)
        x.on_hello(y.me, y.make_hello(t), t)


@pytest.mark.parametrize("boot", [0, 1])
def test_a_restarted_nodes_tcs_are_newer_than_those_its_neighbours_still_hold(boot):
    a, b = OlsrState("a"), OlsrState("b")
    _link(a, b, 0.0)
    b.on_tc("a", a.make_tc(0.0), 0.0)
    _link(a, OlsrState("d"), 0.1)  # a's neighbours change: its TCs' ANSN moves on
    b.on_tc("a", a.make_tc(0.1), 0.1)
    assert b.routes(0.1).get("d") == "a"
    again = OlsrState("a", boot=boot)  # a restarted, empty, within b's hold time of its last TC
    _link(again, b, 0.2)
    _link(again, OlsrState("c"), 0.2)
    b.on_tc("a", again.make_tc(0.2), 0.2)
    # with a boot count, b takes the new TC at once; without, b keeps the old one as newer
    assert (b.routes(0.2).get("c") == "a") == (boot > 0)


# -- the agent -------------------------------------------------------------------------------
def _small() -> tuple[topology.Topology, Any]:
    from agent.planner import plan_mission

    topo = topology.load(write_topology(Path(os.environ["RESTART_TMP"]) / "chain.yaml",
                                        uavs=[{"name": "u1", "start": [0, 0]}],
                                        targets=[{"name": "t1", "pos": [8, 2]}], clock={"max_steps": 12}))
    return topo, plan_mission(topo, "aware", None, True)


@pytest.fixture
def small(tmp_path, monkeypatch):
    monkeypatch.setenv("RESTART_TMP", str(tmp_path))
    return _small()


def _obs(topo, step: int, pos) -> Any:
    from agent.world import Observation

    return Observation(step=step, pos=tuple(pos), reachable=frozenset(topo.radios) - {"u1"}, uav_positions={},
                       own_pictures=frozenset(), home_received=frozenset())


def test_a_resumed_agent_flies_on_with_m_and_an_empty_history(small):
    from agent.loop import Agent

    topo, plan = small
    path = [tuple(p) for p in plan.paths["u1"]]
    s = 3
    log: list[tuple[str, dict]] = []
    agent = Agent(topo, "u1", plan, log=lambda e, **f: log.append((e, f)), deterministic=True, resume_at=s)
    move = agent.decide(_obs(topo, s, path[s]))
    assert ("resumed", {"pos": list(path[s]), "past": "mission plan",
                        "moves": sum(path[i + 1] != path[i] for i in range(s))}) in log
    assert move == (path[s + 1] if path[s + 1] != path[s] else None)  # M's next move
    assert agent.history.observations and all(a.endswith(f",{s})") or f",{s - 2})" in a
                                              for a in agent.history.observations)  # nothing before s
    assert not [e for e, _ in log if e in ("unexpected", "diagnosis")]


def test_a_resumed_agent_off_m_assumes_a_shortest_past_and_stays_consistent(small):
    from agent.loop import Agent

    topo, plan = small
    path = [tuple(p) for p in plan.paths["u1"]]
    here = next(p for p in [(0, 2), (2, 2), (0, 0)] if p != path[4])  # not where M has it at step 4
    log: list[tuple[str, dict]] = []
    agent = Agent(topo, "u1", plan, log=lambda e, **f: log.append((e, f)), deterministic=True, resume_at=4)
    agent.decide(_obs(topo, 4, here))
    (resumed,) = [f for e, f in log if e == "resumed"]
    assert resumed["past"] == "shortest path" and resumed["pos"] == list(here)
    # its own assumed past ends where it is: its position is no surprise to it
    assert not any("at(u1," in a for e, f in log if e == "unexpected" for a in f["atoms"])


def test_the_simulator_resumes_restarted_agents_and_the_plan_holds(tmp_path):
    from agent.simulator import simulate

    result = simulate(topology.load(exp2_with_restarts(tmp_path / "exp2-restart.yaml")))
    assert not result.failed
    assert (result.mission_length, result.total_staleness) == (result.plan.mission_length, result.plan.total_staleness)
    resumed = sorted((u, e["step"], e["past"]) for u, log in result.logs.items() for e in log if e["event"] == "resumed")
    assert resumed == [("u1", 12, "mission plan"), ("u2", 5, "mission plan")]


# -- the emulator ------------------------------------------------------------------------------
def _pids(run_dir: Path, label: str) -> list[dict]:
    return [p for p in json.loads((run_dir / "resources.json").read_text())["pids"] if p["label"] == label]


@pytest.mark.slow
@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_restarted_uavs_are_briefed_again_and_complete_the_mission_as_planned(tmp_path, isolation):
    if isolation == "netns":
        netns_or_skip()
    out = tmp_path / "run"
    first: dict[str, int] = {}

    def on_start(h: Harness) -> None:
        first.update({u: h.nodes[u].proc.pid for u in ("u1", "u2")})

    results = mission.run(exp2_with_restarts(tmp_path / "exp2-restart.yaml"), "aware", isolation, out,
                          on_start=on_start)
    plan = json.loads((out / "plan.json").read_text())
    assert results["isolation"] == isolation and results["error"] is None and not results["failed"]
    assert results["restarts"] == [{"uav": "u2", "step": 5, "briefed": True, "holds_plan": True},
                                   {"uav": "u1", "step": 12, "briefed": True, "holds_plan": True}]
    assert results["crashed"] == []
    # the plan recovered: executed equals planned, every track its planned path
    assert (results["mission_length"], results["total_staleness"]) == (plan["mission_length"], plan["total_staleness"])
    assert results["tracks"] == {u: p[: len(results["tracks"][u])] for u, p in plan["paths"].items()}
    for uav, step in (("u2", 5), ("u1", 12)):
        # a new process: the first one was killed and reaped, the registry says so
        entries = _pids(out, uav)
        assert len(entries) == 2 and entries[0]["pid"] == first[uav] and entries[0]["removed"]
        assert entries[1]["pid"] != first[uav]
        assert not psutil.pid_exists(first[uav]) or registry.process_create_time(first[uav]) != entries[0]["create_time"]
        starts = events(out, uav, "start")
        assert [(e["step"], e.get("boot", 0)) for e in starts] == [(0, 0), (step, 1)]
        briefings = [e for e in events(out, uav, "plan_received") if e["via"] == "briefing"]
        assert [(e["step"], e.get("boot", 0)) for e in briefings] == [(0, 0), (step, 1)]
        assert briefings[1]["pos"] == plan["paths"][uav][step]
        (resumed,) = events(out, uav, "resumed")
        assert (resumed["step"], resumed["past"]) == (step, "mission plan")
        # ... and it carries on: the moves after its restart are M's
        moves = [e for e in events(out, uav, "action") if e["step"] >= step and e["action"]]
        want = [s for s in range(step, len(plan["paths"][uav]) - 1)
                if plan["paths"][uav][s + 1] != plan["paths"][uav][s]]
        assert [m["step"] for m in moves] == want and want
    # u1's storage still held t1's picture, which it had not brought home yet: it did then
    assert briefings[1]["pictures"] == ["t1"]
    assert results["targets"]["t1"]["taken_by"] == "u1"
    # the teammates may explain a restarted UAV's silence; never by anything that did not happen
    logs = {u: [e for e in map(json.loads, open(out / "nodes" / f"{u}.jsonl"))] for u in ("u1", "u2")}
    assert diagnoses.audit(topology.load(out / "topology.yaml"), logs, results["tracks"]).wrong == ()
    assert "u2 restarted at step 5, briefed again" in str(summary_table(results).caption)


@pytest.mark.slow
def test_a_uav_without_its_plan_at_launch_or_after_a_restart_is_reported(tmp_path):
    # u2 waits far from everyone (no radio reaches it, so nothing reaches it over the air);
    # its briefings are lost on the way (the harness believes they were delivered). The
    # run must say that u2 held no plan, at step 0 and after its restart at step 2.
    topo = write_topology(
        tmp_path / "lost.yaml", map={"width": 16, "height": 2, "spacing": 2},
        uavs=[{"name": "u1", "start": [0, 0]}, {"name": "u2", "start": [16, 2]}],
        targets=[{"name": "t1", "pos": [4, 2]}], clock={"max_steps": 6},
        events=[{"step": 2, "restart": "u2"}],
    )
    out = tmp_path / "run"
    lost: list[int] = []

    def drop_briefings(h: Harness) -> None:
        def wrap(name: str) -> None:
            child = h.nodes[name]
            ask = child.ask

            def lossy(message: Any, kind: type, timeout: float | None = 60.0) -> Any:
                if isinstance(message, protocol.Brief):
                    lost.append(message.step)
                    return protocol.Briefed()
                return ask(message, kind, timeout)

            child.ask = lossy  # type: ignore[method-assign]

        wrap("u2")
        restart = h.restart

        def restart_then_wrap(name: str, step: int, t: float) -> Any:
            child = restart(name, step, t)
            wrap(name)
            return child

        h.restart = restart_then_wrap  # type: ignore[method-assign]

    results = mission.run(topo, "aware", "process", out, on_start=drop_briefings)
    assert lost == [0, 2]
    assert results["error"] is None and not results["failed"]  # u1 did the mission alone
    assert results["no_plan_at_start"] == ["u2"]
    assert results["restarts"] == [{"uav": "u2", "step": 2, "briefed": True, "holds_plan": False}]
    caption = str(summary_table(results).caption)
    assert "no mission plan at step 0: u2 hovered without one" in caption
    assert "u2 restarted at step 2 without its plan" in caption
    found = compare.deviations(out)
    assert "u2 had no plan at step 0" in found and "u2 had no plan after its restart at step 2" in found
    # and u2 itself says why it hovers, once per life
    assert [(e["step"], e["reason"]) for e in events(out, "u2", "waiting")] == [(0, "no plan"), (2, "no plan")]
    assert math.isfinite(results["wall_seconds"])


@pytest.mark.slow
def test_a_uav_that_crashed_comes_back_when_restarted(tmp_path):
    # u2 is killed (kill -9) while the clock waits for its decision at step 2: a crash, its
    # radio dead from then on. The scenario restarts it at step 5: a new process, briefed
    # again, resumes its mission from where it hovered (M has it wait there until step 5).
    data = yaml.safe_load((TOPOLOGIES / "exp2-data-mule.yaml").read_text())
    data["name"], data["events"] = "exp2-crash-restart", [{"step": 5, "restart": "u2"}]
    topo = tmp_path / "exp2-crash-restart.yaml"
    topo.write_text(yaml.safe_dump(data, sort_keys=False))
    out = tmp_path / "run"

    def on_start(h: Harness) -> None:
        child = h.nodes["u2"]
        send = child.send

        def kill_after_observe(message: Any) -> None:
            send(message)
            if isinstance(message, protocol.Observe) and message.step == 2:
                os.kill(child.proc.pid, 9)
                child.proc.wait(10)

        child.send = kill_after_observe  # type: ignore[method-assign]

    results = mission.run(topo, "aware", "process", out, on_start=on_start)
    assert results["error"] is None and results["crashed"] == ["u2"]
    assert results["restarts"] == [{"uav": "u2", "step": 5, "briefed": True, "holds_plan": True}]
    track = results["tracks"]["u2"]
    assert track[3] == track[4] == track[5]  # dead, it hovered where its last move took it
    (resumed,) = events(out, "u2", "resumed")
    assert resumed["step"] == 5 and resumed["pos"] == track[5]
    assert len(set(map(tuple, track[5:]))) > 1, "the restarted u2 never moved again"
    assert not results["failed"]
    # its teammate saw it fall silent and come back: a broken radio, repaired
    explained = {a.split(",")[0] for e in events(out, "u1", "diagnosis") for a in e["explanation"] or []}
    assert {"hpd(break(u2)", "hpd(repair(u2)"} <= explained, explained
