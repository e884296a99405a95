"""The step clock: drives a mission through a :class:`~testbed.run.harness.Harness`.

Per step s: apply the faults of s, tell the broker and every node the positions and radio
states of s, run the data phase (``step_seconds`` of emulated time), read what home has
received, then ask each UAV for its move (agents) or take it from the given paths. In
``lockstep`` every clock is frozen while agents reason; in ``realtime`` the air keeps running
and an agent that has not answered within one step's wall time hovers.
"""

from __future__ import annotations

import logging
import subprocess
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from testbed.emu.eventlog import EventLog
from testbed.errors import RunError
from testbed.model.faults import FaultState
from testbed.model.topology import Pos
from testbed.run.harness import Harness

logger = logging.getLogger(__name__)

SYNC_TIMEOUT_S = 60.0  # a child that cannot finish a data phase in this long is broken
DEATH_GRACE_S = 2.0  # after its control channel closed, how long a killed node may take to be gone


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
    outcome: MissionOutcome | None = None,
) -> MissionOutcome:
    """Run the mission to completion or ``max_steps``; never raises for a mere mission failure.

    A node process that dies at any moment is that radio failing (``crashed``), and the
    mission goes on; only the broker dying, or a child that is alive but broken, raises
    :class:`RunError`. ``outcome``, when given, is filled in place, so that a caller still
    has the steps run so far after a RunError (partial results).
    """
    topo = h.topo
    out = outcome if outcome is not None else MissionOutcome()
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
            _broadcast_state(h, step, positions, up, out, ack=not realtime)
            t_end = t + step_s
            h.send("broker", {"op": "run", "step": step, "t0": t, "t1": t_end})
            for name in _live(h):
                _tolerant(h, name, out, lambda n=name: h.send(n, {"op": "run", "step": step, "t0": t, "t1": t_end}))
            time.sleep(step_s / scale)
            t = t_end
            if not h.alive("broker"):
                raise BrokerDied(step)
            if not realtime:
                _barrier(h, out)
            home_report: dict[str, Any] = {}
            if up.get(home) and h.alive(home):
                home_report = _tolerant(h, home, out, lambda: h.request(home, {"op": "report"}, 30.0)) or {}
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
        out.broker_stats = h.request("broker", {"op": "stats"}, 30.0)
        for name in h.nodes:
            if h.alive(name):
                report = _tolerant(h, name, out, lambda n=name: h.request(n, {"op": "report"}, 30.0))
                if report is not None:
                    out.reports[name] = report
    except RunError as err:
        broker = h.broker
        if broker is not None and not isinstance(err, BrokerDied) and _died(broker.proc):
            # however its death showed (a closed channel, a missing answer): one clear message
            raise BrokerDied(len(out.steps)) from None
        raise
    finally:
        out.wall_seconds = time.monotonic() - started
        log.close()
    return out


class BrokerDied(RunError):
    def __init__(self, step: int) -> None:
        super().__init__(f"the broker died (noticed at step {step}); logs and partial results are kept")


def _barrier(h: Harness, out: MissionOutcome) -> None:
    """Wait until the broker and every node have run the whole data phase (lockstep).

    A process that a loaded machine starved of CPU finishes its phase late; reading its
    observations early would make results depend on machine speed.
    """
    h.send("broker", {"op": "sync"})
    names = [n for n in _live(h) if _tolerant(h, n, out, lambda n=n: h.send(n, {"op": "sync"}) or True)]
    h.expect("broker", "synced", SYNC_TIMEOUT_S)
    for name in names:
        _tolerant(h, name, out, lambda n=name: h.expect(n, "synced", SYNC_TIMEOUT_S))


def _died(proc: Any) -> bool:
    try:
        proc.wait(DEATH_GRACE_S)
    except subprocess.TimeoutExpired:
        return False
    return True


def _tolerant(h: Harness, name: str, out: MissionOutcome, call: Callable[[], Any]) -> Any:
    """``call()`` talks to node ``name``; if the node died meanwhile, it crashed: None.

    A node killed between the liveness check and the message (kill -9 at any moment) closes
    its control channel; that is the radio failing, not the run. A node whose channel broke
    while its process lives on is broken: the RunError stands.
    """
    try:
        return call()
    except RunError:
        child = h.nodes.get(name)
        if child is None:
            raise
        if not _died(child.proc):
            raise
        if name not in out.crashed:
            out.crashed.append(name)
        logger.warning("%s died during step; it is a failed radio from now on", name)
        return None


def _live(h: Harness) -> list[str]:
    """Nodes whose process is alive (a failed radio is alive but down: it still gets ticks)."""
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


def _broadcast_state(
    h: Harness, step: int, positions: dict[str, Pos], up: dict[str, bool], out: MissionOutcome, ack: bool
) -> None:
    """Tell the broker and every node the state of ``step``; with ``ack``, wait until all applied it.

    Applying a step can take a node milliseconds (a UAV at a target renders and stores its
    picture). Each process starts its clock when its ``run`` arrives, so one still busy then
    would start late and run behind the others for the whole step: in lockstep the data
    phase starts only once everyone is ready. In realtime an agent may still be reasoning
    (its node reads control messages in order), so nobody waits.
    """
    all_positions = {**{k: list(v) for k, v in h.topo.fixed_positions.items()}, **{k: list(v) for k, v in positions.items()}}
    h.send("broker", {"op": "state", "step": step, "positions": all_positions, "up": up, "ack": ack})
    names = []
    for name in _live(h):
        msg: dict[str, Any] = {"op": "state", "step": step, "up": up[name], "ack": ack}
        if name in positions:
            msg["pos"] = list(positions[name])
        if _tolerant(h, name, out, lambda n=name, m=msg: h.send(n, m) or True):
            names.append(name)
    if ack:
        h.expect("broker", "stated", SYNC_TIMEOUT_S)
        for name in names:
            _tolerant(h, name, out, lambda n=name: h.expect(n, "stated", SYNC_TIMEOUT_S))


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
        h.send("broker", {"op": "run", "step": step, "t0": t, "t1": t + step_s})
        for name in _live(h):
            _tolerant(h, name, out, lambda n=name: h.send(n, {"op": "run", "step": step, "t0": t, "t1": t + step_s}))
    asked = [u for u in asked if _tolerant(h, u, out, lambda u=u: h.send(u, {"op": "observe", "step": step}) or True)]
    deadline = step_s / scale if realtime else h.topo.planner.time_limit_s + 60
    for uav in asked:
        remaining = max(0.05, deadline - (time.monotonic() - started))
        try:
            reply = _tolerant(h, uav, out, lambda u=uav: h.request_reply(u, remaining))
        except TimeoutError:
            moves[uav] = None  # late: it hovers (realtime) ...
            if not realtime:
                raise RunError(f"{uav} did not choose an action within {deadline:.0f} s") from None
            continue
        if reply is None:  # it died while reasoning: a crashed UAV stays where it is
            moves[uav] = None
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
