"""Real faults: kill -9 of a relay, of a UAV, of the broker, in the middle of a run.

A killed relay is that relay failing: the run goes on, routes through it vanish, and an
agent that depended on it explains what it sees by ``break(relay)``. A killed UAV is that
UAV crashing: the run goes on and the other UAV explains it (``aborted``, its radio broken or
``unpredictable``). A killed broker ends the run with one clear line (exit 1 from
``testbed up``), the logs and partial results kept, and nothing of the run left running or
in the kernel.

Every test kills only processes its own run started (pids from the harness or from the
run's ``resources.json``, checked against their recorded start time).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import psutil
import pytest
from emulator_helpers import events, netns_or_skip, wait_for_step, write_paths, write_topology

from testbed import cli, constants
from testbed.emu import kernel, protocol
from testbed.run import mission, registry
from testbed.run.harness import Harness

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def state(tmp_path, monkeypatch) -> Path:
    """A private index of live runs: these tests never see (or clean) other runs' records."""
    path = tmp_path / "state"
    monkeypatch.setenv(registry.STATE_ENV, str(path))
    return path


def _isolation(request_param: str) -> str:
    if request_param == "netns":
        netns_or_skip()
    return request_param


def _record(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "resources.json").read_text())


def _same(pid: int, create_time: float | None) -> bool:
    now = registry.process_create_time(pid)
    return now is not None and create_time is not None and abs(now - create_time) <= 1.0


def assert_nothing_left(run_dir: Path) -> None:
    """No recorded process still running, no namespace of this run, the record closed."""
    record = _record(run_dir)
    alive = [p for p in record["pids"] if _same(p["pid"], p["create_time"])]
    assert alive == [], f"processes of the run still running: {alive}"
    ours = {n for n in kernel.list_namespaces() if n.startswith(f"tb-{record['run_id']}-")}
    assert ours == set(), f"namespaces left: {ours}"
    assert record["closed"] is True
    assert not (Path(os.environ[registry.STATE_ENV]) / f"{record['run_id']}.json").exists()


def _children() -> set[int]:
    return {p.pid for p in psutil.Process().children(recursive=True)}


def kill_after(h: Harness, name: str, kind: type, step: int, via_broker: bool = False) -> None:
    """kill -9 of node ``name`` right after the clock sent it (or the broker) a ``kind``
    message of ``step`` (and wait until it is gone): the clock, or the broker running the
    data phase, then waits for an answer from a dead node, the worst moment."""
    child = h.broker if via_broker else h.nodes[name]
    assert child is not None
    send = child.send

    def wrapped(message: Any) -> None:
        send(message)
        if isinstance(message, kind) and getattr(message, "step", None) == step:
            proc = h.nodes[name].proc
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)

    child.send = wrapped  # type: ignore[method-assign]


# -- a relay -------------------------------------------------------------------------------
@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_killed_relay_is_a_relay_failure_and_the_run_goes_on(tmp_path, isolation):
    isolation = _isolation(isolation)
    # t1 is never visited: the run goes to max_steps; u1 parked at the far end, only via r1
    topo = write_topology(tmp_path / "chain.yaml", targets=[{"name": "t1", "pos": [2, 2]}], clock={"max_steps": 5})
    paths = write_paths(tmp_path / "paths.json", {"u1": [[8, 0]]})
    out = tmp_path / "run"
    before = _children()
    pid: dict[str, int] = {}

    def on_start(h: Harness) -> None:
        pid["r1"] = h.nodes["r1"].proc.pid
        kill_after(h, "r1", protocol.Run, 2, via_broker=True)  # killed while the step-2 data phase runs

    results = mission.run(topo, isolation=isolation, out=out, paths_file=paths, on_start=on_start)
    assert results["error"] is None and results["failed"]  # failed: t1 was never photographed
    assert results["crashed"] == ["r1"]
    assert results["steps_run"] == 6  # the run went on to max_steps
    assert not psutil.pid_exists(pid["r1"]) or registry.process_create_time(pid["r1"]) is None
    # base reached u1 through r1 before the kill, and that route vanished for good after it
    changes = [e["routes"] for e in events(out, "base", "route_change")]
    assert any(r.get("u1") == "r1" for r in changes)
    assert "u1" not in changes[-1] and "r1" not in changes[-1]
    assert "r1" not in results["nodes"]  # a dead node has no report; everyone else has one
    assert {"base", "u1"} <= results["nodes"].keys()
    assert_nothing_left(out)
    assert _children() <= before


def _agents_chain(tmp_path: Path) -> Path:
    """u1 starts at home and photographs t1 at the far end; t1's picture goes home via r1."""
    return write_topology(tmp_path / "chain.yaml", uavs=[{"name": "u1", "start": [0, 0]}],
                          clock={"step_seconds": 3.0, "time_scale": 6.0, "max_steps": 14})


def test_killed_relay_is_diagnosed_as_a_break_by_the_agent(tmp_path):
    topo = _agents_chain(tmp_path)
    out = tmp_path / "run"
    hooks: dict[str, Any] = {}

    def on_start(h: Harness) -> None:
        hooks["h"] = h

    def on_step(rec, _out) -> None:
        if rec.step == 1:  # no wait: the next step may still see it alive for a moment
            os.kill(hooks["h"].nodes["r1"].proc.pid, signal.SIGKILL)

    results = mission.run(topo, "aware", "process", out, on_start=on_start, on_step=on_step)
    assert results["error"] is None
    assert results["crashed"] == ["r1"]
    # the plan relied on r1 to bring t1 home; u1 saw r1 vanish and explained it by a break
    unexpected = [a for e in events(out, "u1", "unexpected") for a in e["atoms"]]
    assert any(a.startswith("obs(in_contact(u1,r1),false,") for a in unexpected)
    explanations = [e["explanation"] for e in events(out, "u1", "diagnosis") if e["explanation"]]
    assert any(a.startswith("hpd(break(r1),") for exp in explanations for a in exp), explanations
    assert events(out, "u1", "plan"), "u1 did not replan after the diagnosis"
    # ... and the replanned mission brought the picture home all the same (u1 flew it back)
    assert not results["failed"] and results["targets"]["t1"]["received_step"] is not None
    assert_nothing_left(out)


# -- a UAV ---------------------------------------------------------------------------------
def _corridor(tmp_path: Path, max_steps: int, **overrides: Any) -> Path:
    """Two UAVs from home, two relays in a row, two targets at the far end."""
    return write_topology(
        tmp_path / "corridor.yaml", map={"width": 12, "height": 4, "spacing": 2}, radio={"range": 4.0},
        relays=[{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
        uavs=[{"name": "u1", "start": [0, 0]}, {"name": "u2", "start": [0, 0]}],
        targets=[{"name": "t1", "pos": [12, 0]}, {"name": "t2", "pos": [12, 4]}],
        clock={"step_seconds": 3.0, "time_scale": 6.0, "max_steps": max_steps}, **overrides,
    )


def test_killed_uav_is_diagnosed_by_the_other_uav(tmp_path):
    topo = _corridor(tmp_path, 16)
    out = tmp_path / "run"
    before = _children()

    def on_start(h: Harness) -> None:
        kill_after(h, "u1", protocol.Observe, 2)  # killed while the clock waits for its decision

    results = mission.run(topo, "aware", "process", out, on_start=on_start)
    assert results["error"] is None
    assert results["crashed"] == ["u1"]
    track = results["tracks"]["u1"]
    assert len(set(map(tuple, track[2:]))) == 1  # a crashed UAV stays where it was (it died at step 2)
    # (only "some": on a machine loaded far beyond its cores, late HELLOs can add spurious
    # breaks to an explanation; the crash itself is always explained)
    diagnoses = [(e["step"], e["explanation"]) for e in events(out, "u2", "diagnosis") if e["explanation"]]
    assert any(a.startswith(("hpd(aborted(u1),", "hpd(break(u1),", "hpd(unpredictable(u1),")) for step, exp in diagnoses if step >= 2
               for a in exp), diagnoses
    assert_nothing_left(out)
    assert _children() <= before


# -- the broker ------------------------------------------------------------------------------
def _up(tmp_path: Path, isolation: str, max_steps: int, state: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    topo = write_topology(tmp_path / "chain.yaml", targets=[{"name": "t1", "pos": [2, 2]}], clock={"max_steps": max_steps})
    paths = write_paths(tmp_path / "paths.json", {"u1": [[8, 0]]})
    env = {**os.environ, registry.STATE_ENV: str(state), "PYTHONUNBUFFERED": "1", **(env or {})}
    return subprocess.Popen(
        [sys.executable, "-m", "testbed", "up", str(topo), "--isolation", isolation, "--out", str(tmp_path / "run"),
         "--paths", str(paths)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )


def pid_of(run_dir: Path, label: str) -> tuple[int, float]:
    (entry,) = [p for p in _record(run_dir)["pids"] if p["label"] == label and not p["removed"]]
    return entry["pid"], entry["create_time"]


@pytest.mark.parametrize("isolation", ["process", "netns"])
def test_broker_crash_ends_the_run_with_one_line_and_leaves_nothing(tmp_path, isolation, state):
    isolation = _isolation(isolation)
    proc = _up(tmp_path, isolation, 30, state)
    out = tmp_path / "run"
    try:
        wait_for_step(proc, 1)
        pid, created = pid_of(out, constants.BROKER)
        assert _same(pid, created)
        os.kill(pid, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr
    errors = [line for line in stderr.splitlines() if line.startswith("testbed up:")]
    assert len(errors) == 1 and "the broker died" in errors[0] and "partial results" in errors[0], stderr
    results = json.loads((out / "results.json").read_text())
    assert results["failed"] is True and "the broker died" in results["error"]
    assert results["steps_run"] >= 2 and len(results["tracks"]["u1"]) == results["steps_run"]  # partial, not empty
    assert results["isolation"] == isolation
    # the logs are kept, and readable
    assert events(out, "base", "link_up")
    assert cli.main(["logs", str(out), "base", "--event", "link_up"]) == 0
    assert cli.main(["render", str(out), "--out", str(tmp_path / "partial.png")]) == 0  # the steps it ran
    assert (tmp_path / "partial.png").stat().st_size > 0
    assert_nothing_left(out)


def test_an_aborted_uav_is_no_longer_asked_and_its_teammate_fetches_its_picture(tmp_path):
    # The world's rule (World.controlled), as in the simulator: an aborted UAV no longer
    # follows its agent, so the clock stops asking it. Asked anyway, its agent replanned every
    # step from where it hovered and told its teammates plans it never flew (in the generated
    # sweep, two missions whose teammates waited for those plans never completed).
    topo = _corridor(tmp_path, 24, events=[{"step": 2, "abort": "u1"}])
    out = tmp_path / "run"
    results = mission.run(topo, "aware", "process", out)
    assert results["error"] is None and not results["failed"], results
    assert len(set(map(tuple, results["tracks"]["u1"][2:]))) == 1  # it hovers from step 2 on
    assert [e["step"] for e in events(out, "u1", "obs")] == [0, 1]  # asked only before it aborted
    explanations = [a for e in events(out, "u2", "diagnosis") for a in e["explanation"] or []]
    assert any(a.startswith("hpd(aborted(u1),") for a in explanations), explanations
    assert_nothing_left(out)


# -- a bug inside a node ----------------------------------------------------------------------
BUGGY_SITE = '''
import os
if os.environ.get("TESTBED_TEST_BUGGY_NODE"):  # only in this test's processes
    from testbed.emu.node import runtime
    _watch = runtime.Node._watch_tick
    def _buggy(self):
        if self.name == os.environ["TESTBED_TEST_BUGGY_NODE"] and self.timeline.now > 7.0:
            raise ZeroDivisionError("a bug in the node")
        return _watch(self)
    runtime.Node._watch_tick = _buggy
'''


@pytest.mark.parametrize("node", ["r1", "u1"])
def test_a_bug_inside_a_node_ends_the_run_at_once_in_one_line_not_as_a_failed_radio(tmp_path, state, node):
    # An exception escaping one of a node's callbacks (here its timer, in step 1) used to be
    # printed by asyncio and ignored: the node never reported its lockstep window done and
    # the run stalled for lockstep.STALL_S (300 s). A node that stops is otherwise a failed
    # radio, so the node says why before it stops, and the run ends with that line.
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BUGGY_SITE)
    proc = _up(tmp_path, "process", 30, state, env={"PYTHONPATH": f"{site}{os.pathsep}{REPO}",
                                                  "TESTBED_TEST_BUGGY_NODE": node})
    out = tmp_path / "run"
    try:
        _, stderr = proc.communicate(timeout=120)  # far less than the 300 s stall
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("testbed up:")]
    want = f"{node}: internal error: ZeroDivisionError: a bug in the node"
    assert len(errors) == 1 and want in errors[0] and "partial results" in errors[0], stderr
    results = json.loads((out / "results.json").read_text())
    assert results["failed"] is True and want in results["error"] and results["crashed"] == []
    assert results["steps_run"] <= 3  # the step the bug hit in, not the 30 steps of the run
    assert "a bug in the node" in (out / "nodes" / f"{node}.stderr").read_text()  # the traceback
    assert_nothing_left(out)


def test_a_node_callback_that_raises_reports_once_and_stops_the_node():
    import asyncio
    import socket

    from testbed.emu.control import AsyncControl, SyncControl
    from testbed.emu.node.__main__ import fail_loudly

    ours, theirs = socket.socketpair()
    outcome: dict[str, Any] = {}

    def bug() -> None:
        raise KeyError("t9")

    async def node() -> None:
        control = await AsyncControl.from_fd(theirs.detach())
        loop = asyncio.get_running_loop()
        failed = fail_loudly(loop, control)
        outcome["before"] = failed()
        loop.call_soon(bug)
        loop.call_soon(bug)  # a second one is not reported again
        try:
            await asyncio.sleep(30)  # the node's serve loop (the test fails after 30 s if never cancelled)
        except asyncio.CancelledError:
            outcome["cancelled"] = True
        outcome["after"] = failed()
        control.close()

    asyncio.run(node())  # node() is the main task, as the node's serve is: fail_loudly cancels it
    harness = SyncControl(ours, "u1")
    reply = harness.recv(5)
    assert isinstance(reply, protocol.Error) and reply.message == "internal error: KeyError: 't9'"
    with pytest.raises(Exception, match="closed"):
        harness.recv(5)  # nothing more, and the channel closed
    assert outcome == {"before": False, "cancelled": True, "after": True}


def test_last_words_are_the_error_a_stopped_child_left_and_nothing_for_a_silent_one(tmp_path):
    import socket

    from testbed.emu.control import SyncControl
    from testbed.run.harness import Child

    def child(lines: list[bytes]) -> Child:
        ours, theirs = socket.socketpair()
        for line in lines:
            theirs.sendall(line)
        theirs.close()  # it stopped
        return Child("r1", None, SyncControl(ours, "r1"), tmp_path / "r1.stderr")  # type: ignore[arg-type]

    error = protocol.encode(protocol.Error("internal error: ValueError: x"))
    stats = protocol.encode(protocol.Stats({}))
    assert child([stats, error]).last_words() == "internal error: ValueError: x"
    assert child([stats]).last_words() is None  # killed: it said nothing of why
    assert child([]).last_words() is None
