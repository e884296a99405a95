#!/usr/bin/env python3
"""The paper's middleware experiment: a mission picture against background video, in the emulator.

Set-up (``topologies/middleware-chain.yaml``): 512 kbit/s radios, a relay chain
u1 - r4 - r3 - r2 - r1 - base (five radio hops, four relays; ``--relays`` changes it) and a
video stream from the far-end relay to home at ``--video-kbps`` for the whole run (default
512: it offers exactly what a radio carries, so the chain is saturated). Each variant is a
real mission: home plans it in clingo and sends the plan over the emulated air to every
node, u1's agent flies it, and every node derives from the plan the steps in which a
picture crosses it (``mission_window`` in its log).

Variants, run in this one process, interleaved, from temporary copies of the scenario:

* ``unaware``: ``middleware.mission_aware: false``, one FIFO for everything;
* ``aware``: mission-aware: control and mission traffic first, background pushed out of a
  full buffer, and background throttled to a tenth of the rate in the plan's windows;
* ``priority_only`` (``--priority-only``): mission-aware but in paths mode (u1 moved along
  the same plan, no plan sent to the nodes), so the window never opens: what class
  priority and push-out alone achieve.

Measured: emulated seconds from the moment the picture can move (u1's ``picture_taken``
event, or after a detour the ``position`` event that has u1 back in range) to home's
``picture_received`` event (base's log), and the staleness in steps (received_step -
taken_step). ``--repeat N`` runs each variant N times (seeds seed, seed+1, ...) and reports
the median; a run whose picture did not arrive by ``max_steps`` counts as slower than every
delivered one (``*_delivered_runs`` says how many arrived). Plan-unaware, routing HELLO/TC
wait in the same FIFO as the video (seconds of queueing at 256 kB), so links time out and
routes flap while the chain is saturated, and in some runs the picture never arrives. The
paper reports 72 s plan-unaware against 24 s plan-aware; the goal here is mission-aware at
least 2x faster.

``--detour D`` (default 1) puts the target D waypoints beyond the chain's end, out of range:
u1 flies out, takes the picture at step D and brings it back into range at step 2D, into a
chain whose queues the video has filled since step 0. ``--detour 0`` parks u1 at its target
from the start (the picture then races the video's start and the first route convergence,
reported as ``route_s``).

    python scripts/middleware_experiment.py [--json] [--repeat 3] [--isolation auto]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from testbed.model import topology
from testbed.run import mission

BASE_TOPOLOGY = ROOT / "topologies" / "middleware-chain.yaml"
PAPER = {"unaware_seconds": 72.0, "aware_seconds": 24.0}
GOAL_SPEEDUP = 2.0
# variant -> (middleware.mission_aware, the plan is sent to the nodes)
VARIANTS = {"unaware": (False, True), "aware": (True, True), "priority_only": (True, False)}
DEFAULTS: dict[str, Any] = {
    "relays": 4, "video_kbps": 512.0, "size_kb": 48.0, "step_seconds": 10.0, "time_scale": 10.0,
    "max_steps": 30, "detour": 1,
}  # fmt: skip


def scenario(
    *,
    mission_aware: bool,
    relays: int = 4,
    video_kbps: float = 512.0,
    size_kb: float = 48.0,
    step_seconds: float = 10.0,
    time_scale: float = 10.0,
    max_steps: int = 30,
    seed: int = 1,
    detour: int = 1,
) -> dict[str, Any]:
    """The topology (as a dict) of one variant."""
    data = yaml.safe_load(BASE_TOPOLOGY.read_text())
    pitch = data["map"]["spacing"]
    end = pitch * (relays + 1)  # the chain's end: in range of the last relay only
    data["name"] = f"middleware-chain-{'aware' if mission_aware else 'unaware'}"
    data["seed"] = seed
    data["map"]["width"] = end + pitch * detour
    data["relays"] = [{"name": f"r{i}", "pos": [pitch * i, 0]} for i in range(1, relays + 1)]
    data["uavs"] = [{"name": "u1", "start": [end, 0]}]
    data["targets"] = [{"name": "t1", "pos": [end + pitch * detour, 0]}]
    data["images"] = {"size_kb": size_kb}
    data["clock"] = {"step_seconds": step_seconds, "time_scale": time_scale, "max_steps": max_steps}
    data["traffic"] = [{"name": "video", "from": f"r{relays}", "to": data["home"]["name"], "kbps": video_kbps}]
    data["middleware"] = {"mission_aware": mission_aware}
    return data


def _events(run_dir: Path, node: str) -> list[dict[str, Any]]:
    with open(run_dir / "nodes" / f"{node}.jsonl") as fh:
        return [json.loads(line) for line in fh if line.strip()]


def measure(run_dir: Path, results: dict[str, Any], home: str, step_seconds: float) -> dict[str, Any]:
    """Figures of one finished run, from the node logs and results.json."""
    u1 = _events(run_dir, "u1")
    taken = [e for e in u1 if e["event"] == "picture_taken"]
    positions = [e for e in u1 if e["event"] == "position"]
    # After a detour the picture can move only once u1 is back where it started, in range.
    back = [e for e in positions if taken and e["step"] > taken[0]["step"] and e["pos"] == positions[0]["pos"]]
    home_events = _events(run_dir, home)
    received = [e for e in home_events if e["event"] in ("picture_received", "picture_stored")]
    routes = [e for e in _events(run_dir, "u1") if e["event"] == "route_change" and home in e.get("routes", {})]
    target = results["targets"].get("t1", {})
    out: dict[str, Any] = {
        "taken_t": taken[0]["t"] if taken else None,
        "back_t": back[0]["t"] if back else None,
        "received_t": min(e["t"] for e in received) if received else None,
        "route_s": routes[0]["t"] if routes else None,  # first time u1 had a route home
        "taken_step": target.get("taken_step"),
        "received_step": target.get("received_step"),
        "delivered_by": received[0].get("peer") if received else None,
        "steps_run": results["steps_run"],
    }
    ready = max(t for t in (out["taken_t"], out["back_t"]) if t is not None) if taken else None
    out["seconds"] = round(out["received_t"] - ready, 3) if ready is not None and out["received_t"] is not None else None
    out["staleness_steps"] = (
        out["received_step"] - out["taken_step"] if out["received_step"] is not None and out["taken_step"] is not None else None
    )
    video = results["nodes"].get(home, {}).get("traffic", {}).get("received", {}).get("video", {})
    run_s = results["steps_run"] * step_seconds
    out["video_kbps_at_home"] = round(video.get("bytes", 0) * 8 / 1000 / run_s, 1) if run_s else None
    out["video_loss"] = video.get("loss")
    out["video_mean_delay_s"] = video.get("mean_delay_s")
    out["transfer"] = {n: {k: v for k, v in f.items() if k in ("bytes_sent", "chunks_retransmitted", "pictures_sent",
                                                                     "pictures_stored")}
                       for n, f in results.get("transfer", {}).items()}  # fmt: skip
    out["scheduler_dropped"] = {
        n: {c: s["dropped"] for c, s in info.get("scheduler", {}).items() if s.get("dropped")}
        for n, info in results["nodes"].items()
    }
    windows = {}
    for node in sorted(results["nodes"]):
        evs = [e for e in _events(run_dir, node) if e["event"] == "mission_window"]
        if evs:
            windows[node] = evs[0]["steps"]
    out["mission_window_steps"] = windows  # from the plan each node received (none in paths mode)
    out["wall_seconds"] = results.get("wall_seconds")
    return out


def run_variant(workdir: Path, variant: str, run_index: int, isolation: str, **params: Any) -> dict[str, Any]:
    """One mission of one variant; its figures."""
    mission_aware, with_plan = VARIANTS[variant]
    data = scenario(mission_aware=mission_aware, **params)
    topo_file = workdir / f"{variant}-{run_index}.yaml"
    topo_file.write_text(yaml.safe_dump(data, sort_keys=False))
    out = workdir / f"run-{variant}-{run_index}"
    paths_file = None
    if not with_plan:  # the same flight, but no plan reaches the nodes
        from agent.planner import plan_mission

        plan = plan_mission(topology.load(topo_file), "aware", deterministic=True)
        paths_file = workdir / f"{variant}-{run_index}-paths.json"
        paths_file.write_text(json.dumps({"paths": plan.to_json()["paths"]}))
    results = mission.run(topo_file, isolation=isolation, out=out, paths_file=paths_file)
    fig = measure(out, results, data["home"]["name"], data["clock"]["step_seconds"])
    fig["isolation"] = results["isolation"]
    fig["seed"] = data["seed"]
    fig["planned"] = {k: results.get(k) for k in ("planned_mission_length", "planned_total_staleness")}
    return fig


def _median(values: list[float | None]) -> float | None:
    """Median where None (not delivered by max_steps) counts as slower than any number: a
    censored sample, so the median is a number while most runs delivered."""
    med = statistics.median([v if v is not None else math.inf for v in values])
    return med if math.isfinite(med) else None


def experiment(
    repeat: int = 3, isolation: str = "auto", keep: Path | None = None, priority_only: bool = False, **params: Any
) -> dict[str, Any]:
    """The variants, ``repeat`` times each (interleaved), in this one call; medians."""
    seed0 = params.pop("seed", 1)
    p = {**DEFAULTS, **params}
    variants = [v for v in VARIANTS if priority_only or v != "priority_only"]
    runs: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="tb-mw-") as tmp:
        workdir = keep if keep is not None else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        for i in range(repeat):
            for v in variants:
                runs[v].append(run_variant(workdir, v, i, isolation, seed=seed0 + i, **p))
    out: dict[str, Any] = {}
    for v, figs in runs.items():
        out[f"{v}_seconds"] = _median([f["seconds"] for f in figs])
        out[f"{v}_staleness_steps"] = _median([f["staleness_steps"] for f in figs])
        out[f"{v}_delivered_runs"] = sum(f["seconds"] is not None for f in figs)
    ua, aw = out["unaware_seconds"], out["aware_seconds"]
    out["speedup"] = round(ua / aw, 2) if ua and aw else None
    if ua is None and aw:
        # Plan-unaware never delivered (in most runs): at least the time it was given, from
        # u1's return into range (step 2 * detour) to the end of the last step.
        given = p["step_seconds"] * (p["max_steps"] + 1 - 2 * p["detour"])
        out["speedup_at_least"] = round(given / aw, 2)
    if priority_only and ua and out["priority_only_seconds"]:
        out["priority_only_speedup"] = round(ua / out["priority_only_seconds"], 2)
    out["goal_speedup"] = GOAL_SPEEDUP
    out["meets_goal"] = (out["speedup"] or out.get("speedup_at_least") or 0) >= GOAL_SPEEDUP
    out["paper"] = PAPER
    out["repeat"] = repeat
    radio = yaml.safe_load(BASE_TOPOLOGY.read_text())["radio"]
    out["params"] = {**p, "seed": seed0, "bandwidth_kbps": radio["bandwidth_kbps"]}
    out["hops"] = p["relays"] + 1
    out["isolation"] = runs["aware"][0]["isolation"]
    out["runs"] = runs
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=3, help="runs per variant; the median is reported (default 3)")
    ap.add_argument("--isolation", choices=mission.ISOLATIONS, default="auto")
    d = DEFAULTS
    ap.add_argument("--relays", type=int, default=d["relays"], help="relays in the chain (hops = relays + 1; default %(default)s)")
    ap.add_argument("--video-kbps", type=float, default=d["video_kbps"],
                    help="background video rate (default %(default)g: the radio rate)")
    ap.add_argument("--size-kb", type=float, default=d["size_kb"], help="picture size (default %(default)g)")
    ap.add_argument("--step-seconds", type=float, default=d["step_seconds"], help="emulated seconds per step (default %(default)g)")
    ap.add_argument("--time-scale", type=float, default=d["time_scale"],
                    help="emulated seconds per wall second (default %(default)g)")
    ap.add_argument("--max-steps", type=int, default=d["max_steps"])
    ap.add_argument("--detour", type=int, default=d["detour"],
                    help="waypoints from the chain's end to the target (default %(default)s)")
    ap.add_argument("--priority-only", action="store_true", help="also run mission-aware without the plan's window")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", type=Path, help="write the topologies and run directories here instead of a temp dir")
    args = ap.parse_args(argv)
    if args.relays < 3:
        ap.error("--relays: at least 3 (a chain of at least four hops)")
    if args.detour < 0 or args.repeat < 1:
        ap.error("--detour must be >= 0 and --repeat >= 1")
    result = experiment(
        repeat=args.repeat, isolation=args.isolation, keep=args.keep, priority_only=args.priority_only,
        relays=args.relays, video_kbps=args.video_kbps, size_kb=args.size_kb, step_seconds=args.step_seconds,
        time_scale=args.time_scale, max_steps=args.max_steps, detour=args.detour, seed=args.seed,
    )  # fmt: skip
    if args.json:
        print(json.dumps(result))
        return 0
    p = result["params"]
    print(f"Mission picture ({p['size_kb']:g} kB) across {result['hops']} hops at 512 kbit/s, video "
          f"{p['video_kbps']:g} kbit/s from r{p['relays']} to home; {p['step_seconds']:g} s steps; detour "
          f"{p['detour']}; {result['isolation']} isolation; median of {result['repeat']}")  # fmt: skip
    print(f"{'middleware':14} {'seconds':>8} {'staleness':>10} {'paper':>6}  runs (s)")
    for v in result["runs"]:
        secs = ", ".join(str(r["seconds"]) for r in result["runs"][v])
        paper = PAPER.get(f"{v}_seconds")
        print(f"{v:14} {str(result[v + '_seconds']):>8} {str(result[v + '_staleness_steps']):>10} "
              f"{paper if paper is not None else '':>6}  {secs}  ({result[v + '_delivered_runs']} delivered)")  # fmt: skip
    if "speedup_at_least" in result:
        print(f"plan-unaware never delivered in most runs: speedup at least {result['speedup_at_least']}")
    if "priority_only_speedup" in result:
        print(f"priority and push-out alone (no plan window): speedup {result['priority_only_speedup']}")
    print(f"speedup {result['speedup']} (goal >= {GOAL_SPEEDUP:g}): {'met' if result['meets_goal'] else 'NOT MET'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
