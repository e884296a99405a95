"""``testbed up TOPOLOGY``: run one mission in the emulator, live progress, a summary table."""

from __future__ import annotations

import argparse
import signal
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from testbed import constants
from testbed.run import mission, registry
from testbed.run.harness import Harness
from testbed.run.stepper import MissionOutcome, StepRecord


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("topology", metavar="TOPOLOGY", help="scenario YAML file")
    p.add_argument("--strategy", default="aware", choices=mission.STRATEGIES, help="planning strategy (default aware)")
    p.add_argument("--replanning", default=constants.DEFAULT_REPLANNING, choices=constants.REPLANNING,
                   help="isolated: each UAV replans alone; share: UAVs in contact exchange plans; "
                        f"joint: they also plan jointly (default {constants.DEFAULT_REPLANNING})")
    p.add_argument("--isolation", default="auto", choices=mission.ISOLATIONS,
                   help="netns: a network namespace per node; process: plain processes on loopback; auto: netns where possible")
    p.add_argument("--out", metavar="DIR", help="run directory (default runs/<scenario>-<strategy>-<time>)")
    p.add_argument("--paths", metavar="FILE.json", help="move UAVs along these paths instead of running agents")
    p.add_argument("--quiet", "-q", action="store_true", help="no live display, only the summary")


_stop_signal: int | None = None  # set by the first SIGTERM / SIGINT


def _terminate(signum: int, frame: Any) -> None:
    global _stop_signal
    _stop_signal = signum
    raise KeyboardInterrupt  # unwinds through every context manager: teardown runs


def _check_stop() -> None:
    """Raise again if a stop signal came: a KeyboardInterrupt raised while Python runs a
    ``__del__`` or a callback is printed and dropped, and the run would go on to its end."""
    if _stop_signal is not None:
        raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    global _stop_signal
    _stop_signal = None
    previous = {sig: signal.signal(sig, _terminate) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        return _run(args)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run(args: argparse.Namespace) -> int:
    console = Console(stderr=False)
    err = Console(stderr=True, soft_wrap=True)  # a warning or status stays one line, whatever the width
    left = registry.leftovers()
    if left:
        err.print(f"[yellow]warning:[/] {len(left)} crashed run(s) left namespaces or processes; `testbed clean` removes them")
    live: Live | None = None
    current: Harness | None = None

    def on_start(h: Harness) -> None:
        nonlocal live, current
        _check_stop()
        current = h
        err.print(f"run {h.run_id}: isolation {h.isolation_used} ({h.isolation_reason}), {len(h.nodes)} nodes, out {h.out}")
        if not args.quiet and console.is_terminal:
            live = Live(_progress(None, None, h), console=console, refresh_per_second=4, transient=True)
            live.start()

    def on_step(rec: StepRecord, out: MissionOutcome) -> None:
        assert current is not None
        _check_stop()
        if live is not None:
            live.update(_progress(rec, out, current))
        elif not args.quiet:
            got = len(rec.received)
            console.print(f"step {rec.step:3d}: {got}/{len(current.topo.targets)} pictures home, home routes {rec.routes}"
                          + (f", faults {rec.faults}" if rec.faults else ""))

    try:
        results = mission.run(args.topology, args.strategy, args.isolation, args.out, args.paths, on_start, on_step,
                              replanning=args.replanning)
    finally:
        if live is not None:
            live.stop()
    console.print(summary_table(results))
    return 1 if results["failed"] else 0


def _progress(rec: StepRecord | None, out: MissionOutcome | None, h: Harness) -> Table:
    table = Table(title=f"{h.topo.name} ({h.strategy}, {h.isolation_used})", show_header=True)
    for col in ("step", "pictures home", "home routes", "UAVs", "faults"):
        table.add_column(col)
    if rec is not None:
        uavs = ", ".join(f"{u}@{list(p)}" for u, p in rec.positions.items())
        table.add_row(str(rec.step), f"{len(rec.received)}/{len(h.topo.targets)}", str(rec.routes), uavs,
                      ", ".join(f"{f['kind']} {f['node']}" for f in rec.faults) or "-")
    return table


def summary_table(results: dict[str, Any]) -> Table:
    status = "FAILED" if results["failed"] else "complete"
    table = Table(title=f"{results['scenario']} / {results['strategy']}: mission {status}")
    for col in ("target", "taken", "by", "received", "staleness", "planned taken", "planned received"):
        table.add_column(col, justify="right")
    planned = results.get("planned_targets") or {}
    for name, row in results["targets"].items():
        p = planned.get(name, {})
        table.add_row(name, _s(row["taken_step"]), row["taken_by"] or "-", _s(row["received_step"]), _s(row["staleness"]),
                      _s(p.get("taken_step")), _s(p.get("received_step")))
    table.add_section()
    table.add_row("mission length", "", "", _s(results["mission_length"]), "", "", _s(results.get("planned_mission_length")))
    table.add_row("total staleness", "", "", "", _s(results["total_staleness"]), "", _s(results.get("planned_total_staleness")))
    notes = [results["error"]] if results.get("error") else []
    if results.get("no_plan_at_start"):
        notes.append(f"no mission plan at step 0: {', '.join(results['no_plan_at_start'])} hovered without one")
    unbriefed = sorted(u for u, ok in (results.get("briefed") or {}).items() if not ok)
    if unbriefed:
        notes.append(f"not briefed before launch: {', '.join(unbriefed)}")
    for r in results.get("restarts") or []:
        if r.get("error"):
            notes.append(f"{r['uav']} could not be restarted at step {r['step']}: {r['error']}")
        elif r.get("holds_plan") is False or r.get("briefed") is False:
            notes.append(f"{r['uav']} restarted at step {r['step']} without its plan")
        else:
            notes.append(f"{r['uav']} restarted at step {r['step']}" + (", briefed again" if r.get("briefed") else ""))
    if notes:
        table.caption = "; ".join(notes)
    return table


def _s(v: object) -> str:
    return "-" if v is None else str(v)
