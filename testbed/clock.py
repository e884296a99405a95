"""The step clock: drives a mission through a :class:`~testbed.harness.Harness`.

Per step s: apply the faults of s, tell the broker and every node the positions and radio
states of s, run the data phase (``step_seconds`` of emulated time), read what home has
received, then ask each UAV for its move (agents) or take it from the given paths. In
``lockstep`` every clock is frozen while agents reason; in ``realtime`` the air keeps running
and an agent that has not answered within one step's wall time hovers.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from testbed.errors import RunError
from testbed.eventlog import EventLog
from testbed.faults import FaultState
from testbed.harness import Harness
from testbed.topology import Pos

logger = logging.getLogger(__name__)

SYNC_TIMEOUT_S = 60.0  # a child that cannot finish a data phase in this long is broken


@dataclass
class StepRecord:
    step: int
    positions: dict[str, Pos]
    up: dict[str, bool]
    received: dict[str, int]
    routes: int
    faults: list[dict]
    moves: dict[str, Pos | None]


@dataclass
class MissionOutcome:
    steps: list[StepRecord] = field(default_factory=list)
    received: dict[str, dict[str, Any]] = field(default_factory=dict)  # home's report per target
    completed_step: int | None = None
    plan: dict[str, Any] | None = None
    reports: dict[str, dict[str, Any]] = field(default_factory=dict)
    broker_stats: dict[str, Any] = field(default_factory=dict)
    crashed: list[str] = field(default_factory=list)
    wall_seconds: float = 0.0


Progress = Callable[[StepRecord, MissionOutcome], None]


def run_mission(
    h: Harness,
    paths: dict[str, list[Pos]] | None = None,
    on_step: Progress | None = None,
    plan_timeout_s: float | None = None,
    plan: dict[str, Any] | None = None,
) -> MissionOutcome:
    """Run the mission to completion or ``max_steps``; never raises for a mere mission failure."""
    topo = h.topo
    out = MissionOutcome()
    started = time.monotonic()
    log = EventLog(h.out / "nodes" / "clock.jsonl", "clock")
    faults = FaultState(topo)
    positions: dict[str, Pos] = dict(topo.uav_starts)
    step_s, scale = topo.clock.step_seconds, topo.clock.time_scale
    realtime = topo.clock.mode == "realtime"
    targets = {t.name for t in topo.targets}
    home = topo.home.name
    t = 0.0
    out.plan = plan
    try:
        if h.agents:
            timeout = plan_timeout_s if plan_timeout_s is not None else topo.planner.time_limit_s + 60
            reply = h.request(home, {"op": "plan", "strategy": h.strategy}, timeout)
            out.plan = reply.get("plan")
        for step in range(topo.clock.max_steps + 1):
            applied = faults.apply(step)
            for f in applied:
                log.emit("fault", t=t, step=step, **f)
            up = _effective_up(h, faults.up, out)
            _broadcast_state(h, step, positions, up)
            t_end = t + step_s
            for name in ["broker", *_live(h, up)]:
                h.send(name, {"op": "run", "step": step, "t0": t, "t1": t_end})
            time.sleep(step_s / scale)
            t = t_end
            if not h.alive("broker"):
                raise RunError("the broker died during the data phase; logs and partial results are kept")
            if not realtime:
                _barrier(h, up)
            home_report = h.request(home, {"op": "report"}, 30.0) if up.get(home) and h.alive(home) else {}
            for target, info in home_report.get("received", {}).items():
                out.received.setdefault(target, info)
            moves, t = _decide(h, step, positions, faults, paths, up, t, realtime, out)
            record = StepRecord(
                step=step,
                positions=dict(positions),
                up=dict(up),
                received={k: v["received_step"] for k, v in out.received.items()},
                routes=len(home_report.get("routes", {})),
                faults=applied,
                moves=moves,
            )
            out.steps.append(record)
            if on_step is not None:
                on_step(record, out)
            if targets <= out.received.keys():
                out.completed_step = step
                break
            positions = _advance(faults, positions, moves)
        for name in ["broker", *h.nodes]:
            if h.alive(name):
                out.reports[name] = h.request(name, {"op": "stats" if name == "broker" else "report"}, 30.0)
        out.broker_stats = out.reports.pop("broker", {})
    finally:
        out.wall_seconds = time.monotonic() - started
        log.close()
    return out


def _barrier(h: Harness, up: dict[str, bool]) -> None:
    """Wait until the broker and every node have run the whole data phase (lockstep).

    A process that a loaded machine starved of CPU finishes its phase late; reading its
    observations early would make results depend on machine speed.
    """
    names = ["broker", *_live(h, up)]
    for name in names:
        h.send(name, {"op": "sync"})
    for name in names:
        h.expect(name, "synced", SYNC_TIMEOUT_S)


def _live(h: Harness, up: dict[str, bool]) -> list[str]:
    return [name for name in h.nodes if h.alive(name)]


def _effective_up(h: Harness, up: dict[str, bool], out: MissionOutcome) -> dict[str, bool]:
    """A node whose process died is a radio that failed (kill -9 of a relay is a relay failure)."""
    effective = dict(up)
    for name in up:
        if not h.alive(name):
            effective[name] = False
            if name not in out.crashed:
                out.crashed.append(name)
    return effective


def _broadcast_state(h: Harness, step: int, positions: dict[str, Pos], up: dict[str, bool]) -> None:
    all_positions = {**{k: list(v) for k, v in h.topo.fixed_positions.items()}, **{k: list(v) for k, v in positions.items()}}
    h.send("broker", {"op": "state", "step": step, "positions": all_positions, "up": up})
    for name in _live(h, up):
        msg: dict[str, Any] = {"op": "state", "step": step, "up": up[name]}
        if name in positions:
            msg["pos"] = list(positions[name])
        h.send(name, msg)


def _decide(
    h: Harness,
    step: int,
    positions: dict[str, Pos],
    faults: FaultState,
    paths: dict[str, list[Pos]] | None,
    up: dict[str, bool],
    t: float,
    realtime: bool,
    out: MissionOutcome,
) -> tuple[dict[str, Pos | None], float]:
    """Each UAV's chosen move at the end of ``step`` (None: hover)."""
    moves: dict[str, Pos | None] = {}
    if paths is not None:
        for uav in h.topo.uav_names:
            path = paths.get(uav, [])
            moves[uav] = tuple(path[step + 1]) if step + 1 < len(path) else None  # type: ignore[assignment]
        return moves, t
    asked = [u for u in h.topo.uav_names if h.alive(u) and up.get(u, False)]
    scale, step_s = h.topo.clock.time_scale, h.topo.clock.step_seconds
    started = time.monotonic()
    if realtime:
        # The air keeps running while the agents reason: one step's worth of emulated time.
        for name in ["broker", *_live(h, up)]:
            h.send(name, {"op": "run", "step": step, "t0": t, "t1": t + step_s})
    for uav in asked:
        h.send(uav, {"op": "observe", "step": step})
    deadline = step_s / scale if realtime else h.topo.planner.time_limit_s + 60
    for uav in asked:
        remaining = max(0.05, deadline - (time.monotonic() - started))
        try:
            reply = h.request_reply(uav, remaining)
        except TimeoutError:
            moves[uav] = None  # late: it hovers (realtime) ...
            if not realtime:
                raise RunError(f"{uav} did not choose an action within {deadline:.0f} s") from None
            continue
        move = reply.get("move")
        moves[uav] = (int(move[0]), int(move[1])) if move is not None else None
    if realtime:
        t += min(step_s, (time.monotonic() - started) * scale)
    return moves, t


def _advance(faults: FaultState, positions: dict[str, Pos], moves: dict[str, Pos | None]) -> dict[str, Pos]:
    nxt = {}
    for uav, pos in positions.items():
        try:
            nxt[uav] = faults.next_position(uav, pos, moves.get(uav))
        except ValueError as err:
            logger.warning("%s; it hovers", err)
            nxt[uav] = pos
    return nxt
