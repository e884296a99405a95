"""The step clock: drives a mission through a :class:`~testbed.run.harness.Harness`.

Before step 0, home plans the mission and every UAV is briefed with the plan (as real UAVs
are loaded before take-off); a UAV whose process is restarted (a ``restart`` event) is
briefed again, with the step and its position. Per step s: apply the faults of s, tell the broker and every
node the positions and radio states of s, run the data phase (``step_seconds`` of emulated
time), read what home has received, then ask each UAV for its move (agents) or take it from
the given paths.

In ``lockstep`` the data phase is the broker's: it keeps every node's virtual time
(:mod:`testbed.emu.lockstep`) and answers :class:`~testbed.emu.protocol.Ran` when the phase
has run, however long that takes on the wall clock; agents reason while time stands still.
In ``realtime`` the air and the nodes follow the wall clock and an agent that has not
answered within one step's wall time hovers.
"""

from __future__ import annotations

import logging
import subprocess
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from agent.budget import WALL_SAFETY
from testbed import constants
from testbed.emu import protocol
from testbed.emu.eventlog import EventLog
from testbed.errors import ReportedError, RunError
from testbed.model.topology import Pos
from testbed.model.world import Faults
from testbed.run.harness import Child, Harness

logger = logging.getLogger(__name__)

SYNC_TIMEOUT_S = 60.0  # a child that cannot apply a step in this long is broken
PHASE_TIMEOUT_S = 1800.0  # a lockstep data phase that has not finished in this long is stuck
POLL_S = 0.5  # while a phase runs: how often to look for node processes that died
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
    briefed: dict[str, bool] = field(default_factory=dict)  # UAV -> briefed with the plan before launch
    no_plan_at_start: list[str] = field(default_factory=list)  # UAVs that had no plan to fly at step 0
    # Restart events carried out: {uav, step, briefed (None: no plan to brief, paths given),
    # holds_plan (from its agent's answer at that step), error (it could not be started)}
    restarts: list[dict[str, Any]] = field(default_factory=list)
    reports: dict[str, dict[str, Any]] = field(default_factory=dict)
    broker_stats: dict[str, Any] = field(default_factory=dict)
    crashed: list[str] = field(default_factory=list)
    wall_seconds: float = 0.0
    wall: dict[str, float] = field(default_factory=dict)  # where the wall time went: plan, phases, agents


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
    mission goes on; only the broker dying, a child that is alive but broken, or one that
    said why it stopped (:class:`ReportedError`), raises :class:`RunError`. ``outcome``,
    when given, is filled in place, so that a caller still has the steps run so far after a
    RunError (partial results).
    """
    topo = h.topo
    out = outcome if outcome is not None else MissionOutcome()
    started = time.monotonic()
    log = EventLog(h.out / "nodes" / f"{constants.STEPPER}.jsonl", constants.STEPPER)
    faults = Faults(topo)
    positions: dict[str, Pos] = dict(topo.uav_starts)
    step_s, scale = topo.clock.step_seconds, topo.clock.time_scale
    realtime = topo.clock.mode == "realtime"
    targets = {t.name for t in topo.targets}
    home = h.nodes[topo.home.name]
    broker = h.broker
    assert broker is not None
    t = 0.0
    out.plan = plan
    briefing: dict[str, Any] | None = None  # the plan every UAV is loaded with (and again after a restart)
    try:
        if h.agents:
            # Home plans in deterministic mode: a conflict budget, with a wall-clock safety net
            # WALL_SAFETY times the budget (agent/budget.py) that a loaded machine may need.
            timeout = plan_timeout_s if plan_timeout_s is not None else topo.planner.time_limit_s * WALL_SAFETY + 60
            w0 = time.monotonic()
            planned = home.ask(protocol.MakePlan(h.strategy), protocol.Planned, timeout)
            _spent(out, "plan", w0)
            out.plan = {**planned.plan, **planned.timings}
            briefing = planned.plan
            _brief(h, briefing, out)
        for step in range(topo.clock.max_steps + 1):
            applied = faults.apply(step)
            for f in applied:
                # The clock's record names the radio the fault hit: its own name is the log's.
                log.emit("fault", t=t, step=step, radio=f["node"], **{k: v for k, v in f.items() if k != "node"})
            for f in applied:
                if f["kind"] == "restart":
                    _restart(h, f["node"], step, t, positions[f["node"]], briefing, out)
            up = _effective_up(h, faults.up, out)
            _broadcast_state(h, step, t, positions, up, out, ack=not realtime)
            t_end = t + step_s
            if realtime:
                _run_realtime(h, step, t, t_end, out)
                time.sleep(step_s / scale)
            else:
                w0 = time.monotonic()
                _run_lockstep(h, step, t, t_end, out)
                _spent(out, "phases", w0)
            t = t_end
            if not broker.alive():
                raise BrokerDied(step)
            home_report: dict[str, Any] = {}
            if up.get(home.name) and home.alive():
                reply = _tolerant(h, home.name, out, lambda: home.ask(protocol.GetReport(t), protocol.Report, 30.0))
                home_report = reply.report if reply is not None else {}
            for target, info in home_report.get("received", {}).items():
                out.received.setdefault(target, info)
            w0 = time.monotonic()
            moves, t = _decide(h, step, t, paths, up, realtime, out, faults)
            _spent(out, "agents", w0)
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
        out.broker_stats = broker.ask(protocol.GetStats(), protocol.Stats, 30.0).stats
        for name, child in h.nodes.items():
            if child.alive():
                reply = _tolerant(h, name, out, lambda c=child: c.ask(protocol.GetReport(t), protocol.Report, 30.0))
                if reply is not None:
                    out.reports[name] = reply.report
    except RunError as err:
        if not isinstance(err, BrokerDied) and _died(broker.proc):
            # however its death showed (a closed channel, a missing answer): one clear message
            raise BrokerDied(len(out.steps)) from None
        raise
    finally:
        out.wall_seconds = time.monotonic() - started
        log.close()
    return out


def _spent(out: MissionOutcome, what: str, since: float) -> None:
    out.wall[what] = round(out.wall.get(what, 0.0) + time.monotonic() - since, 3)


class BrokerDied(RunError):
    def __init__(self, step: int) -> None:
        super().__init__(f"the broker died (noticed at step {step}); logs and partial results are kept")


def _brief(h: Harness, plan: dict[str, Any], out: MissionOutcome) -> None:
    """Load every UAV with the mission plan before launch, wherever it starts."""
    for uav in h.topo.uav_names:
        child = h.nodes[uav]
        ok = _tolerant(h, uav, out, lambda c=child: c.ask(protocol.Brief(plan), protocol.Briefed, 30.0))
        out.briefed[uav] = ok is not None


def _restart(h: Harness, uav: str, step: int, t: float, pos: Pos, plan: dict[str, Any] | None,
             out: MissionOutcome) -> None:
    """A ``restart`` event: the UAV's process is killed and started again, empty, at the start
    of ``step``; then it is briefed as before launch, with the step and where it is."""
    record: dict[str, Any] = {"uav": uav, "step": step, "briefed": False}
    out.restarts.append(record)
    try:
        h.restart(uav, step, t)
    except ReportedError:
        raise  # it said why it could not start: a bug, not a crash
    except RunError as err:  # it could not be started again: a UAV that crashed
        logger.warning("%s: restart at step %d failed: %s", uav, step, err)
        record["error"] = str(err)
        if uav not in out.crashed:
            out.crashed.append(uav)
        return
    if plan is None:
        record["briefed"] = None  # moved along given paths: there is no plan to hold
        return
    brief = protocol.Brief(plan, step, (int(pos[0]), int(pos[1])))
    ok = _tolerant(h, uav, out, lambda c=h.nodes[uav]: c.ask(brief, protocol.Briefed, 30.0))
    record["briefed"] = ok is not None


def _run_lockstep(h: Harness, step: int, t0: float, t1: float, out: MissionOutcome) -> None:
    """The broker runs the data phase in virtual time; meanwhile, a node that dies is told to it."""
    broker = h.broker
    assert broker is not None
    broker.send(protocol.Run(step, t0, t1, _live(h)))
    started = time.monotonic()
    while True:
        try:
            reply = broker.control.recv(POLL_S)
        except TimeoutError:
            if not broker.alive():
                raise BrokerDied(step) from None
            dead = [n for n, c in h.nodes.items() if not c.alive() and n not in out.crashed]
            _unless_reported(h, dead)
            if dead:
                out.crashed.extend(dead)
                logger.warning("%s died during step %d; failed radios from now on", ", ".join(dead), step)
                broker.send(protocol.Dead(dead))
            if time.monotonic() - started > PHASE_TIMEOUT_S:
                raise RunError(f"the data phase of step {step} did not finish within {PHASE_TIMEOUT_S:.0f} s") from None
            continue
        except Exception as err:  # noqa: BLE001 - a closed channel: the broker is gone
            if not broker.alive() or _died(broker.proc):
                raise BrokerDied(step) from None
            raise RunError(f"{broker.name}: {err}") from None
        if isinstance(reply, protocol.Ran):
            return
        if isinstance(reply, protocol.Error):
            raise ReportedError(f"{broker.name}: {reply.message}")
        raise RunError(f"{broker.name}: expected Ran, got {type(reply).__name__}")


def _run_realtime(h: Harness, step: int, t0: float, t1: float, out: MissionOutcome) -> None:
    run = protocol.Run(step, t0, t1)
    assert h.broker is not None
    h.broker.send(run)
    for name in _live(h):
        _tolerant(h, name, out, lambda c=h.nodes[name]: c.send(run))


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
    except ReportedError:
        raise  # it answered, with an error: broken, not dead
    except RunError:
        child = h.nodes.get(name)
        if child is None:
            raise
        if not _died(child.proc):
            raise
        _unless_reported(h, [name])
        if name not in out.crashed:
            out.crashed.append(name)
        logger.warning("%s died during step; it is a failed radio from now on", name)
        return None


def _unless_reported(h: Harness, stopped: list[str]) -> None:
    """Nodes whose process has stopped are failed radios, unless one said why it stopped (a
    bug it hit, testbed.emu.node.__main__.fail_loudly): then the run ends with that line."""
    for name in stopped:
        words = h.nodes[name].last_words()
        if words is not None:
            raise ReportedError(f"{name}: {words}")


def _live(h: Harness) -> list[str]:
    """Nodes whose process is alive (a failed radio is alive but down: it still gets ticks)."""
    return [name for name, child in h.nodes.items() if child.alive()]


def _effective_up(h: Harness, up: dict[str, bool], out: MissionOutcome) -> dict[str, bool]:
    """A node whose process died is a radio that failed (kill -9 of a relay is a relay failure)."""
    effective = dict(up)
    _unless_reported(h, [n for n in up if not h.nodes[n].alive() and n not in out.crashed])
    for name in up:
        if not h.nodes[name].alive():
            effective[name] = False
            if name not in out.crashed:
                out.crashed.append(name)
    return effective


def _broadcast_state(
    h: Harness, step: int, t: float, positions: dict[str, Pos], up: dict[str, bool], out: MissionOutcome, ack: bool
) -> None:
    """Tell the broker and every node the state of ``step``; with ``ack``, wait until all applied it.

    In realtime an agent may still be reasoning (its node reads control messages in order),
    so nobody waits; in lockstep time stands still until everyone has applied the step.
    """
    assert h.broker is not None
    all_positions = {**h.topo.fixed_positions, **positions}
    h.broker.send(protocol.AirState(step, {k: (int(v[0]), int(v[1])) for k, v in all_positions.items()}, up, ack))
    names = []
    for name in _live(h):
        msg = protocol.NodeState(step, t, up[name], positions.get(name), ack)
        if _tolerant(h, name, out, lambda c=h.nodes[name], m=msg: c.send(m) or True):
            names.append(name)
    if ack:
        h.broker.expect(protocol.Stated, SYNC_TIMEOUT_S)
        for name in names:
            _tolerant(h, name, out, lambda c=h.nodes[name]: c.expect(protocol.Stated, SYNC_TIMEOUT_S))


def _decide(
    h: Harness,
    step: int,
    t: float,
    paths: dict[str, list[Pos]] | None,
    up: dict[str, bool],
    realtime: bool,
    out: MissionOutcome,
    faults: Faults,
) -> tuple[dict[str, Pos | None], float]:
    """Each UAV's chosen move at the end of ``step`` (None: hover).

    Only the agents that decide their UAV's move are asked (the world's rule,
    ``World.controlled``): a UAV whose radio is down, or that aborted or was diverted, no
    longer follows its agent. Asking anyway would have the agent of an aborted UAV replan
    every step from where it hovers and tell its teammates plans it never flies.
    """
    moves: dict[str, Pos | None] = {}
    if paths is not None:
        for uav in h.topo.uav_names:
            path = paths.get(uav, [])
            moves[uav] = tuple(path[step + 1]) if step + 1 < len(path) else None  # type: ignore[assignment]
        return moves, t
    asked = [u for u in h.topo.uav_names
             if h.nodes[u].alive() and up.get(u, False) and not faults.overridden(u)]
    scale, step_s = h.topo.clock.time_scale, h.topo.clock.step_seconds
    started = time.monotonic()
    if realtime:
        # The air keeps running while the agents reason: one step's worth of emulated time.
        _run_realtime(h, step, t, t + step_s, out)
    observe = protocol.Observe(step, t)
    asked = [u for u in asked if _tolerant(h, u, out, lambda c=h.nodes[u]: c.send(observe) or True)]
    deadline = step_s / scale if realtime else h.topo.planner.time_limit_s + 60
    for uav in asked:
        remaining = max(0.05, deadline - (time.monotonic() - started))
        child = h.nodes[uav]
        try:
            reply = _tolerant(h, uav, out, lambda c=child: _action(c, step, remaining))
        except TimeoutError:
            moves[uav] = None  # late: it hovers (realtime) ...
            if not realtime:
                raise RunError(f"{uav} did not choose an action within {deadline:.0f} s") from None
            continue
        moves[uav] = reply.move if reply is not None else None  # None: it died while reasoning
        if step == 0 and reply is not None and reply.why == "no plan":
            out.no_plan_at_start.append(uav)  # an error the run reports, never silence
        for record in out.restarts:
            if record["uav"] == uav and record["step"] == step and reply is not None:
                record["holds_plan"] = reply.why != "no plan"  # so is a restarted UAV without one
    if realtime:
        t += min(step_s, (time.monotonic() - started) * scale)
    return moves, t


def _action(child: Child, step: int, timeout: float) -> protocol.Action:
    """An agent's answer for ``step``; TimeoutError when it has not answered in time.

    In realtime an agent that missed a step's deadline answers that step later: its move
    is stale (the UAV hovered instead) and is dropped, never applied to a later step."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:  # (a zero timeout would make the socket non-blocking, not time out)
            raise TimeoutError(f"{child.name} did not answer step {step} in time")
        try:
            reply = child.control.recv(left)
        except TimeoutError:
            raise
        except Exception as err:  # noqa: BLE001 - a closed channel or a malformed answer
            raise RunError(f"{child.name}: {err}{child.stderr_tail()}") from None
        if isinstance(reply, protocol.Error):
            raise ReportedError(f"{child.name}: {reply.message}")
        if not isinstance(reply, protocol.Action):
            raise RunError(f"{child.name}: expected Action, got {type(reply).__name__}")
        if reply.step == step:
            return reply
        if reply.step > step:
            raise RunError(f"{child.name}: answered step {reply.step} when asked for step {step}")
        logger.info("%s: its move for step %d came too late; dropped", child.name, reply.step)


def _advance(faults: Faults, positions: dict[str, Pos], moves: dict[str, Pos | None]) -> dict[str, Pos]:
    nxt = {}
    for uav, pos in positions.items():
        try:
            nxt[uav] = faults.next_position(uav, pos, moves.get(uav))
        except ValueError as err:
            logger.warning("%s; it hovers", err)
            nxt[uav] = pos
    return nxt
