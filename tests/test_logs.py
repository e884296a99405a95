"""`testbed logs` and testbed.report.logreader on small run directories written with EventLog."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from testbed.cli import main
from testbed.emu.eventlog import EVENTS, EventLog
from testbed.errors import InputError
from testbed.report import logreader

ROOT = Path(__file__).resolve().parents[1]

# (node, t, step, event, fields), written in this order, deliberately not in time order.
EVENTS_WRITTEN = [
    ("base", 0.0, 0, "start", {"role": "home", "isolation": "process", "addr": ["127.0.0.1", 4000]}),
    ("u1", 0.0, 0, "start", {"role": "uav", "isolation": "process", "addr": ["127.0.0.1", 4002]}),
    ("r1", 0.0, 0, "start", {"role": "relay", "isolation": "process", "addr": ["127.0.0.1", 4001]}),
    ("u1", 1.5, 0, "link_up", {"neighbour": "r1"}),
    ("r1", 1.2, 0, "link_up", {"neighbour": "u1"}),
    ("u1", 5.0, 1, "position", {"pos": [0, 1]}),
    ("u1", 5.0, 0, "obs", {"obs": ["h(at(u1,(0,0)),0)"]}),  # same t, earlier step: goes first
    ("base", 5.0, 1, "route_change", {"routes": {"u1": "r1"}}),  # same t and step: base before u1
    ("r1", 7.25, 1, "fault", {"kind": "fail"}),
    ("base", 12.0, 2, "picture_received", {"target": "t1", "received_step": 2}),
    ("u1", 12.0, 2, "action", {"action": "move(u1,(0,2))"}),
    ("u1", 12.0, 2, "plan", {"plan": [], "seconds": 0.01, "optimal": True}),  # same key: u1's own order
]
MERGED = [  # (t, step, node, event)
    (0.0, 0, "base", "start"),
    (0.0, 0, "r1", "start"),
    (0.0, 0, "u1", "start"),
    (1.2, 0, "r1", "link_up"),
    (1.5, 0, "u1", "link_up"),
    (5.0, 0, "u1", "obs"),
    (5.0, 1, "base", "route_change"),
    (5.0, 1, "u1", "position"),
    (7.25, 1, "r1", "fault"),
    (12.0, 2, "base", "picture_received"),
    (12.0, 2, "u1", "action"),
    (12.0, 2, "u1", "plan"),
]


def write_run(run: Path, events=EVENTS_WRITTEN) -> Path:
    (run / "nodes").mkdir(parents=True, exist_ok=True)
    logs: dict[str, EventLog] = {}
    try:
        for node, t, step, event, fields in events:
            if node not in logs:
                logs[node] = EventLog(run / "nodes" / f"{node}.jsonl", node)
            logs[node].emit(event, t=t, step=step, **fields)
    finally:
        for log in logs.values():
            log.close()
    (run / "nodes" / "u1.stderr").write_text("a node's stderr: not a log\n")
    (run / "results.json").write_text("{}")
    return run


@pytest.fixture
def run(tmp_path) -> Path:
    return write_run(tmp_path / "run")


def logs_cli(capsys, *args: str) -> tuple[int, list[str], list[str]]:
    code = main(["logs", *map(str, args)])
    out, err = capsys.readouterr()
    return code, out.splitlines(), err.splitlines()


def keys(lines: list[str]) -> list[tuple]:
    return [(r["t"], r["step"], r["node"], r["event"]) for r in map(json.loads, lines)]


# -- merging and filtering -------------------------------------------------------------------
def test_json_output_is_merged_by_time_step_node(run, capsys):
    code, out, err = logs_cli(capsys, run, "--json")
    assert (code, err) == (0, [])
    assert keys(out) == MERGED


def test_json_output_is_the_events_themselves(run, capsys):
    _, out, _ = logs_cli(capsys, run, "--json")
    records = [json.loads(line) for line in out]
    written = {(n, t, s, e): f for n, t, s, e, f in EVENTS_WRITTEN}
    for r in records:
        assert {k: v for k, v in r.items() if k not in logreader.REQUIRED} == written[(r["node"], r["t"], r["step"], r["event"])]


def test_human_output_one_line_per_event(run, capsys):
    code, out, err = logs_cli(capsys, run)
    assert (code, err, len(out)) == (0, [], len(MERGED))
    for line, (t, step, node, event) in zip(out, MERGED):
        fields = line.split()
        assert fields[:4] == [f"{t:.3f}", f"s{step}", node, event]
    assert out[6].split()[4:] == ['routes={"u1":"r1"}']
    assert out[3].split()[4:] == ["neighbour=u1"]
    assert out[0].split()[4:] == ["role=home", "isolation=process", 'addr=["127.0.0.1",4000]']


def test_nodes_select_logs(run, capsys):
    code, out, _ = logs_cli(capsys, run, "u1", "r1", "--json")
    assert code == 0
    assert keys(out) == [k for k in MERGED if k[2] in ("u1", "r1")]


@pytest.mark.parametrize("names", [["link_up"], ["start", "fault"], ["plan", "action", "goal"]])
def test_event_filter(run, capsys, names):
    args = [a for name in names for a in ("--event", name)]
    code, out, _ = logs_cli(capsys, run, *args, "--json")
    assert code == 0
    assert keys(out) == [k for k in MERGED if k[3] in names]


def test_event_filter_with_nothing_left_prints_nothing(run, capsys):
    assert logs_cli(capsys, run, "base", "--event", "goal") == (0, [], [])


# -- errors: exit 2, one line ----------------------------------------------------------------
def one_error(capsys, *args) -> str:
    code, out, err = logs_cli(capsys, *args)
    assert code == 2 and out == [] and len(err) == 1, (code, out, err)
    assert err[0].startswith("testbed logs: ")
    return err[0]


def test_unknown_event_lists_the_valid_ones(run, capsys):
    message = one_error(capsys, run, "--event", "link_up", "--event", "linkup")
    assert "--event linkup: unknown event name" in message
    assert all(name in message for name in EVENTS)


def test_unknown_node(run, capsys):
    message = one_error(capsys, run, "u1", "u7")
    assert message == f"testbed logs: {run}: no log for node 'u7' (nodes with logs: base, r1, u1)"


def test_missing_run_dir(tmp_path, capsys):
    assert one_error(capsys, tmp_path / "nope") == f"testbed logs: {tmp_path / 'nope'}: no such run directory"


def test_not_a_run_dir(tmp_path, capsys):
    (tmp_path / "results.json").write_text("{}")
    assert one_error(capsys, tmp_path) == f"testbed logs: {tmp_path}: not a run directory (no nodes/ folder)"
    assert "not a directory" in one_error(capsys, tmp_path / "results.json")


def test_empty_run(tmp_path, capsys):
    (tmp_path / "nodes").mkdir()
    assert "empty run (no node logs in nodes/)" in one_error(capsys, tmp_path)
    (tmp_path / "nodes" / "u1.jsonl").write_bytes(b"")
    (tmp_path / "nodes" / "base.jsonl").write_bytes(b"\n")
    assert "empty run (no events in its node logs)" in one_error(capsys, tmp_path)


def test_truncated_last_line_is_a_warning(run, capsys):
    with (run / "nodes" / "r1.jsonl").open("ab") as fh:
        fh.write(b'{"t":13.0,"step":3,"node":"r1","event":"lin')
    code, out, err = logs_cli(capsys, run, "--json")
    assert code == 0
    assert keys(out) == MERGED
    assert len(err) == 1
    assert err[0].startswith(f"testbed logs: warning: {run / 'nodes' / 'r1.jsonl'}:4: skipping a truncated last line")


def test_last_line_without_newline_that_is_complete_is_kept(run, capsys):
    with (run / "nodes" / "r1.jsonl").open("ab") as fh:
        fh.write(b'{"t":13.0,"step":3,"node":"r1","event":"goal"}')
    code, out, err = logs_cli(capsys, run, "--json")
    assert (code, err) == (0, [])
    assert keys(out) == [*MERGED, (13.0, 3, "r1", "goal")]


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"{not json", "not a JSON object: '{not json'"),
        (b"[1, 2, 3]", "not a testbed event (a JSON list, not an object)"),
        (b'{"t": 1, "step": 1, "event": "goal"}', "not a testbed event (missing node)"),
        (b'{"t": "1", "step": 1, "node": "u1", "event": "goal"}', "not a testbed event (t is '1'"),
        (b'{"t": 1, "step": 1.5, "node": "u1", "event": "goal"}', "not a testbed event (step is 1.5"),
        (b'{"t": 1, "step": 1, "node": "u2", "event": "goal"}', "not a testbed event of u1 (node is 'u2')"),
        (b'{"t": 1, "step": 1, "node": "u1", "event": "party"}', "unknown event name 'party'"),
        (b"\xff\xfe garbage", "not a JSON object"),
    ],
)
def test_corrupt_middle_line_names_file_and_line(tmp_path, capsys, line, reason):
    run = write_run(tmp_path / "run")
    path = run / "nodes" / "u1.jsonl"
    lines = path.read_bytes().split(b"\n")
    lines.insert(2, line)  # after u1's second event: line 3 of its log
    path.write_bytes(b"\n".join(lines))
    message = one_error(capsys, run)
    assert message.startswith(f"testbed logs: {path}:3: ")
    assert reason in message


# -- following -------------------------------------------------------------------------------
def append(path: Path, data: bytes) -> None:
    with path.open("ab") as fh:
        fh.write(data)


def line(node: str, t: float, step: int, event: str = "goal") -> bytes:
    return json.dumps({"t": t, "step": step, "node": node, "event": event}).encode() + b"\n"


def test_the_clock_s_fault_records_name_the_radio_also_in_runs_recorded_before_the_radio_field(tmp_path):
    nodes = tmp_path / "old" / "nodes"
    nodes.mkdir(parents=True)
    old = {"t": 30.0, "step": 6, "node": "r5", "event": "fault", "kind": "fail"}  # as the clock wrote it then
    new = {"t": 45.0, "step": 9, "node": "@clock", "event": "fault", "radio": "r5", "kind": "recover"}
    (nodes / "@clock.jsonl").write_text(json.dumps(old) + "\n" + json.dumps(new) + "\n")
    got = logreader.open_run(tmp_path / "old").read_all()
    assert [(r["node"], r["radio"], r["kind"]) for r in got] == [("@clock", "r5", "fail"), ("@clock", "r5", "recover")]
    (nodes / "u1.jsonl").write_text(json.dumps({**old, "node": "r5"}) + "\n")  # elsewhere it is still refused
    with pytest.raises(InputError, match="not a testbed event of u1"):
        logreader.open_run(tmp_path / "old").read_all()


def test_follow_yields_appended_lines_and_waits_for_partial_ones(run):
    logs = logreader.open_run(run, follow=True)
    assert [(r["t"], r["step"], r["node"], r["event"]) for r in logs.read_available()] == MERGED
    stop = threading.Event()
    seen: list[tuple] = []
    errors: list[BaseException] = []

    def consume() -> None:
        try:
            for batch in logs.follow(stop, poll_seconds=0.02):
                seen.extend((r["t"], r["node"]) for r in batch)
        except BaseException as err:  # pragma: no cover - reported below
            errors.append(err)

    follower = threading.Thread(target=consume)
    follower.start()
    try:
        u1, r1 = run / "nodes" / "u1.jsonl", run / "nodes" / "r1.jsonl"
        whole = line("u1", 20.0, 4)
        append(u1, whole[:10])  # half a line: must wait, not fail
        append(r1, line("r1", 19.0, 4))
        assert wait_until(lambda: seen == [(19.0, "r1")])
        time.sleep(0.1)
        assert seen == [(19.0, "r1")] and not errors
        append(u1, whole[10:])
        with EventLog(run / "nodes" / "u2.jsonl", "u2") as log:  # a node log that appears later
            log.emit("start", t=21.0, step=4, role="uav", isolation="process", addr=None)
        assert wait_until(lambda: seen[1:] == [(20.0, "u1"), (21.0, "u2")] or len(seen) > 3)
        assert seen == [(19.0, "r1"), (20.0, "u1"), (21.0, "u2")]
    finally:
        stop.set()
        follower.join(timeout=5)
    assert not follower.is_alive()
    assert not errors


def test_follow_stops_on_a_line_that_is_corrupt_once_complete(run):
    logs = logreader.open_run(run, ["u1"], follow=True)
    logs.read_available()
    append(run / "nodes" / "u1.jsonl", b"garbage\n")
    with pytest.raises(InputError, match=r"u1\.jsonl:7: not a JSON object"):
        next(logs.follow(threading.Event(), poll_seconds=0.01))


def test_follow_accepts_a_run_that_has_not_started(tmp_path):
    (tmp_path / "nodes").mkdir()
    logs = logreader.open_run(tmp_path, follow=True)
    assert logs.read_available() == []
    with EventLog(tmp_path / "nodes" / "base.jsonl", "base") as log:
        log.emit("goal", t=1, step=1)
    assert [r["node"] for r in logs.read_available()] == ["base"]


def wait_until(predicate, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


@pytest.mark.parametrize("ignored", [False, True])
def test_follow_command_until_ctrl_c(run, ignored):
    """The real command in its own process: prints what is appended, ends cleanly on SIGINT,
    also when started with SIGINT ignored (as a shell starts a background job)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [sys.executable, "-m", "testbed", "logs", str(run), "u1", "base", "--follow", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
        preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if ignored else None,
    )
    lines: list[bytes] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, b"")), daemon=True)
    reader.start()
    try:
        expected = len([k for k in MERGED if k[2] in ("u1", "base")])
        assert wait_until(lambda: len(lines) >= expected, timeout=30), proc.stderr.read1() if proc.poll() else lines
        append(run / "nodes" / "u1.jsonl", line("u1", 30.0, 6, "action")[:7])
        append(run / "nodes" / "r1.jsonl", line("r1", 30.5, 6))  # not a selected node
        append(run / "nodes" / "base.jsonl", line("base", 31.0, 6))
        append(run / "nodes" / "u1.jsonl", line("u1", 30.0, 6, "action")[7:])
        assert wait_until(lambda: len(lines) >= expected + 2, timeout=10)
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover - a failure, but leave nothing behind
            proc.kill()
            proc.wait()
            raise
        reader.join(timeout=5)
    assert code == 0
    assert proc.stderr.read() == b""
    got = [(r["t"], r["node"]) for r in map(json.loads, lines[expected:])]
    assert sorted(got) == [(30.0, "u1"), (31.0, "base")]
