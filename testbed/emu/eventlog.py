"""Per-node event logs: JSON lines, one object per event, a fixed documented set of names.

Every line has ``t`` (emulated seconds), ``step``, ``node`` and ``event``. Each line is one
``write`` on a file opened for appending, so a crash can cut only the last line; the reader
skips a truncated last line and says so.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Iterator

EVENTS: dict[str, str] = {
    "start": "the process started (field: role; the broker: mode; boot: how many times it was started before, for a restarted node)",
    "stop": "the node process is shutting down",
    "link_up": "a neighbour became symmetric (field: neighbour)",
    "link_down": "a neighbour's entry expired (field: neighbour)",
    "route_change": "the routing table changed (fields: routes {dest: next_hop})",
    "mpr": "this node's MPR set changed (field: mprs)",
    "picture_taken": "a UAV photographed a target (fields: target, sha256, bytes)",
    "chunk_sent": "a picture chunk left this node (fields: target, peer, chunk, retransmit)",
    "picture_stored": "a verified picture was stored here (fields: target, peer)",
    "picture_rejected": "a reassembled picture failed its SHA-256 check (fields: target, peer)",
    "picture_received": "home holds a verified picture (fields: target, received_step)",
    "traffic": "background flow counters for the step (fields: flow, sent, received)",
    "fault": "a fault was applied to this node, or in @clock's log to the radio named by field radio (fields: kind: fail|recover|abort|divert|restart; to, for divert)",
    "position": "this UAV's position for the step (field: pos)",
    "plan_received": "this node holds the mission plan (fields: steps, via: briefing | air; a UAV briefed after a restart also: boot, pos, pictures: those its storage still held)",
    "resumed": "a restarted UAV's agent starts at this step with an empty history (fields: pos, past: mission plan | shortest path, the own past it assumes, moves)",
    "waiting": "this UAV hovers and says why, once per reason (field: reason: no plan | plan ended | ...)",
    "mission_window": "steps in which the plan moves pictures home across this node; the mission-aware middleware throttles background flows then (field: steps)",
    "obs": "observations the agent recorded (field: obs, a list of ASP atoms)",
    "unexpected": "observations that contradict the expectation (field: atoms)",
    "diagnosis": "explanation of unexpected observations (fields: explanation, moves, seconds, since; discarded: observations set aside as the network lagging the model; bound: the budget, conflicts|wall, that cut the search short; stale: true when it ran out before any explanation and the previous one is kept)",
    "plan": "a new plan (fields: plan, seconds, optimal; joint: the UAV whose joint plan this is; bound: the budget that cut the search short; stale: true when out of budget before any plan and P is kept)",
    "action": "the action the agent chose (field: action)",
    "off_course": "the plan's next waypoint is not one move from this UAV's position (it did not fly the plan meanwhile, e.g. while its radio was down): it replans (fields: pos, waypoint, plan_step: the step the plan was made at, expected: where the plan has it now)",
    "stalled": "idle with pictures missing at home and no progress: replans rely less on the others (fields: mode alone|carry, missing)",
    "goal": "the agent believes the goal achieved",
    "plan_heard": "a teammate's plan arrived and is now this agent's model of it (fields: from, plan_step: the step it was made at, steps, plan, path, explanation: what it rests on)",
    "joint_plan": "this UAV, the smallest name in contact, planned for the UAVs in contact (fields: members, plan)",
    "plan_shared": "a teammate in contact holds this UAV's current plan (field: to)",
    "solver": "one reasoning call (fields: call, ground_seconds, solve_seconds)",
    "error": "a recoverable error inside the node (field: message)",
}

# Fields that measure the wall clock (how long a reasoning call took): the one part of a
# lockstep run that may differ between machines. Everything else is the determinism contract.
WALL_FIELDS = frozenset({"seconds", "ground_seconds", "solve_seconds"})

logger = logging.getLogger(__name__)


def comparable(record: dict[str, Any]) -> dict[str, Any]:
    """An event without its wall-clock fields: what two lockstep runs must agree on."""
    return {k: v for k, v in record.items() if k not in WALL_FIELDS}


class EventLog:
    """Appends events of one node to ``path``."""

    def __init__(self, path: str | Path, node: str) -> None:
        self.path, self.node = Path(path), node
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def emit(self, event: str, *, t: float, step: int, **fields: Any) -> None:
        if event not in EVENTS:
            raise ValueError(f"undocumented log event {event!r}")
        if "node" in fields:  # (t, step and event are parameters) it would say the record is another node's
            raise ValueError(f"log event {event!r}: fields ['node'] are the record's own")
        record = {"t": round(t, 4), "step": step, "node": self.node, "event": event, **fields}
        os.write(self._fd, (json.dumps(record, separators=(",", ":"), default=str) + "\n").encode())

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> "EventLog":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read(path: str | Path) -> Iterator[dict[str, Any]]:
    """Yield the events of one log; raise ValueError naming the line that is not an event."""
    path = Path(path)
    with path.open("rb") as fh:
        lines = fh.read().split(b"\n")
    for number, raw in enumerate(lines, 1):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            if number == len(lines):  # no newline after it: a crash cut the final line
                logger.warning("%s:%d: skipping a truncated last line (%d bytes)", path, number, len(raw))
                return  # everything before it stands
            raise ValueError(f"{path}:{number}: not a JSON object") from None
        if not isinstance(record, dict) or not {"t", "step", "node", "event"} <= record.keys():
            raise ValueError(f"{path}:{number}: not a testbed event (needs t, step, node, event)")
        yield record
