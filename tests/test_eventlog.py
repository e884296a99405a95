"""The per-node event log: what EventLog writes and what read() accepts."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest

from testbed.emu.eventlog import EVENTS, EventLog, read


def test_emit_writes_one_json_object_per_line(tmp_path):
    path = tmp_path / "nodes" / "u1.jsonl"  # the folder is created
    with EventLog(path, "u1") as log:
        log.emit("start", t=0, step=0, role="uav", isolation="process", addr=["127.0.0.1", 1])
        log.emit("link_up", t=1.234567, step=3, neighbour="r1")
        log.emit("fault", t=2.5, step=4, kind="fail", where=Path("/x"))  # non-JSON values as text
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b"" and len(lines) == 4
    first, second, third = (json.loads(line) for line in lines[:3])
    assert list(first)[:4] == ["t", "step", "node", "event"]
    assert first == {"t": 0, "step": 0, "node": "u1", "event": "start", "role": "uav",
                     "isolation": "process", "addr": ["127.0.0.1", 1]}
    assert second == {"t": 1.2346, "step": 3, "node": "u1", "event": "link_up", "neighbour": "r1"}
    assert third["where"] == "/x"


def test_undocumented_event_is_refused(tmp_path):
    with EventLog(tmp_path / "a.jsonl", "a") as log:
        with pytest.raises(ValueError, match="undocumented log event 'teleport'"):
            log.emit("teleport", t=0, step=0)
    assert (tmp_path / "a.jsonl").read_bytes() == b""


def test_a_field_cannot_pose_as_the_record_s_own_keys(tmp_path):
    # The step clock once logged a relay's failure with node="r5" as a field: the record then
    # said it was r5's, and `testbed logs` refused the clock's log of every run with faults.
    with EventLog(tmp_path / "@clock.jsonl", "@clock") as log:
        with pytest.raises(ValueError, match=r"fields \['node'\] are the record's own"):
            log.emit("fault", t=0, step=0, kind="fail", node="r5")
        log.emit("fault", t=0, step=0, kind="fail", radio="r5")
    assert [json.loads(line)["node"] for line in (tmp_path / "@clock.jsonl").read_text().splitlines()] == ["@clock"]


def test_events_are_documented():
    assert {"link_up", "link_down", "route_change", "picture_taken", "chunk_sent", "picture_received", "obs",
            "unexpected", "diagnosis", "plan", "action", "fault"} <= EVENTS.keys()
    assert all(isinstance(text, str) and text for text in EVENTS.values())


def test_two_writers_append_whole_lines(tmp_path):
    path = tmp_path / "n.jsonl"
    with EventLog(path, "n") as a, EventLog(path, "n") as b:
        for i in range(50):
            (a if i % 2 else b).emit("obs", t=i, step=i, obs=["x" * 100])
    assert [r["step"] for r in read(path)] == list(range(50))


def test_close_is_idempotent(tmp_path):
    log = EventLog(tmp_path / "n.jsonl", "n")
    log.close()
    log.close()


def test_read_round_trips(tmp_path):
    path = tmp_path / "n.jsonl"
    with EventLog(path, "n") as log:
        log.emit("plan", t=1, step=1, plan=[["move", "u1", [0, 1]]], seconds=0.5, optimal=True)
        log.emit("goal", t=2, step=2)
    assert list(read(path)) == [
        {"t": 1, "step": 1, "node": "n", "event": "plan", "plan": [["move", "u1", [0, 1]]], "seconds": 0.5,
         "optimal": True},
        {"t": 2, "step": 2, "node": "n", "event": "goal"},
    ]


def test_read_skips_truncated_last_line_and_says_so(tmp_path, caplog):
    path = tmp_path / "n.jsonl"
    with EventLog(path, "n") as log:
        log.emit("goal", t=1, step=1)
    with path.open("ab") as fh:
        fh.write(b'{"t": 2, "step": 2, "no')
    with caplog.at_level(logging.WARNING, logger="testbed.emu.eventlog"):
        assert [r["t"] for r in read(path)] == [1]
    assert "truncated last line" in caplog.text and "n.jsonl:2" in caplog.text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b'{"t":1,"step":1,"node":"n","event":"goal"}\nnot json\n{"t":2,"step":2,"node":"n","event":"goal"}\n',
         "n.jsonl:2: not a JSON object"),
        # A final line with its newline was written whole: if it is not JSON it is corrupt, not cut.
        (b'{"t":1,"step":1,"node":"n","event":"goal"}\n{"t": 2, "st\n', "n.jsonl:2: not a JSON object"),
        (b'[1, 2]\n', "n.jsonl:1: not a testbed event"),
        (b'{"t": 1, "node": "n", "event": "goal"}\n', "n.jsonl:1: not a testbed event"),
    ],
)
def test_read_names_the_bad_line(tmp_path, content, message):
    path = tmp_path / "n.jsonl"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=message):
        list(read(path))
