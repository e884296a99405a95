#!/usr/bin/env python3
"""The paper's middleware experiment: a mission picture against background video, in the emulator.

Set-up (``topologies/middleware-chain.yaml``): 512 kbit/s radios, a relay chain
u1 - r4 - r3 - r2 - r1 - base (five radio hops, four relays; ``--relays`` changes it), the
UAV parked at its target so that it takes its picture at the start, and a video stream
from the far-end relay to home at ``--video-kbps`` (default 480, near the radio rate) for
the whole run. The same scenario runs twice in this process, written to a temporary
directory with ``middleware.mission_aware: false`` and ``true``, in paths mode (the UAV is
moved by the given path, no agents, so no plan: the mission-aware scheduler works by its
class priority and buffer push-out alone; the plan's throttle window never opens).

Measured: emulated seconds from the ``picture_taken`` event (u1's log) to home's
``picture_received`` event (base's log), and the staleness in steps (received_step -
taken_step). ``--repeat N`` runs each variant N times (seeds seed, seed+1, ...) and reports
the median; a run whose picture did not arrive by ``max_steps`` counts as slower than every
delivered one (``*_delivered_runs`` says how many arrived). Plan-unaware, routing HELLO/TC
wait in the same FIFO as the video (seconds of queueing at 256 kB), so links time out and
routes flap while the chain is saturated: that, more than the bandwidth share, is what
delays the picture, and in some runs it never arrives. The paper reports 72 s plan-unaware against 24 s plan-aware; the goal here is
mission-aware at least 2x faster.

By default the picture is taken at step 0, together with the start of the video and of
routing (its time includes the first route convergence, reported as ``route_s``).
``--arrive-step K`` instead parks the UAV one waypoint away, out of range, until step K, so
that the picture enters a chain whose queues the video has already filled.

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

from testbed import mission  # noqa: E402

BASE_TOPOLOGY = ROOT / "topologies" / "middleware-chain.yaml"
PAPER = {"unaware_seconds": 72.0, "aware_seconds": 24.0}
GOAL_SPEEDUP = 2.0


def scenario(
    *,
    mission_aware: bool,
    relays: int = 4,
    video_kbps: float = 480.0,
    size_kb: float = 48.0,
    step_seconds: float = 10.0,
    time_scale: float = 10.0,
    max_steps: int = 30,
    seed: int = 1,
    arrive_step: int = 0,
) -> tuple[dict[str, Any], dict[str, list[list[int]]]]:
    """The topology (as a dict) and the UAV's path for one variant."""
    data = yaml.safe_load(BASE_TOPOLOGY.read_text())
    pitch = data["map"]["spacing"]
    far = pitch * (relays + 1)
    data["name"] = f"middleware-chain-{'aware' if mission_aware else 'unaware'}"
    data["seed"] = seed
    data["map"]["width"] = far
    data["relays"] = [{"name": f"r{i}", "pos": [pitch * i, 0]} for i in range(1, relays + 1)]
    start = [far, pitch] if arrive_step > 0 else [far, 0]  # (far, pitch) is out of everyone's range
    data["uavs"] = [{"name": "u1", "start": start}]
    data["targets"] = [{"name": "t1", "pos": [far, 0]}]
    data["images"] = {"size_kb": size_kb}
    data["clock"] = {"step_seconds": step_seconds, "time_scale": time_scale, "max_steps": max_steps}
    data["traffic"] = [{"name": "video", "from": f"r{relays}", "to": data["home"]["name"], "kbps": video_kbps}]
    data["middleware"] = {"mission_aware": mission_aware}
    path = [start] * arrive_step + [[far, 0]]
    return data, {"u1": path}


def _events(run_dir: Path, node: str) -> list[dict[str, Any]]:
    with open(run_dir / "nodes" / f"{node}.jsonl") as fh:
        return [json.loads(line) for line in fh if line.strip()]


def measure(run_dir: Path, results: dict[str, Any], home: str, step_seconds: float) -> dict[str, Any]:
    """Figures of one finished run, from the node logs and results.json."""
    taken = [e for e in _events(run_dir, "u1") if e["event"] == "picture_taken"]
    home_events = _events(run_dir, home)
    received = [e for e in home_events if e["event"] in ("picture_received", "picture_stored")]
    routes = [e for e in _events(run_dir, "u1") if e["event"] == "route_change" and home in e.get("routes", {})]
    target = results["targets"].get("t1", {})
    out: dict[str, Any] = {
        "taken_t": taken[0]["t"] if taken else None,
        "received_t": min(e["t"] for e in received) if received else None,
        "route_s": routes[0]["t"] if routes else None,  # first time u1 had a route home
        "taken_step": target.get("taken_step"),
        "received_step": target.get("received_step"),
        "delivered_by": received[0].get("peer") if received else None,
        "steps_run": results["steps_run"],
    }
    out["seconds"] = (
        round(out["received_t"] - out["taken_t"], 3) if out["taken_t"] is not None and out["received_t"] is not None else None
    )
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
    out["wall_seconds"] = results.get("wall_seconds")
    return out


def run_variant(workdir: Path, mission_aware: bool, run_index: int, isolation: str, **params: Any) -> dict[str, Any]:
    label = "aware" if mission_aware else "unaware"
    topo, paths = scenario(mission_aware=mission_aware, **params)
    topo_file = workdir / f"{label}-{run_index}.yaml"
    topo_file.write_text(yaml.safe_dump(topo, sort_keys=False))
    paths_file = workdir / f"{label}-{run_index}-paths.json"
    paths_file.write_text(json.dumps({"paths": paths}))
    out = workdir / f"run-{label}-{run_index}"
    results = mission.run(topo_file, isolation=isolation, out=out, paths_file=paths_file)
    fig = measure(out, results, topo["home"]["name"], topo["clock"]["step_seconds"])
    fig["isolation"] = results["isolation"]
    fig["seed"] = topo["seed"]
    return fig


def experiment(repeat: int = 3, isolation: str = "auto", keep: Path | None = None, **params: Any) -> dict[str, Any]:
    """Both variants, ``repeat`` times each (interleaved), in this one call; medians."""
    seed0 = params.pop("seed", 1)
    runs: dict[str, list[dict[str, Any]]] = {"unaware": [], "aware": []}
    with tempfile.TemporaryDirectory(prefix="tb-mw-") as tmp:
        workdir = keep if keep is not None else Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        for i in range(repeat):
            for aware in (False, True):
                fig = run_variant(workdir, aware, i, isolation, seed=seed0 + i, **params)
                runs["aware" if aware else "unaware"].append(fig)
    out: dict[str, Any] = {}
    for label, figs in runs.items():
        # A picture not delivered by max_steps counts as slower than any delivered one (a
        # censored sample): the median is a number while most runs delivered it.
        secs = [f["seconds"] if f["seconds"] is not None else math.inf for f in figs]
        med = statistics.median(secs)
        out[f"{label}_seconds"] = med if math.isfinite(med) else None
        stale = [f["staleness_steps"] if f["staleness_steps"] is not None else math.inf for f in figs]
        med = statistics.median(stale)
        out[f"{label}_staleness_steps"] = med if math.isfinite(med) else None
        out[f"{label}_delivered_runs"] = sum(f["seconds"] is not None for f in figs)
    ua, aw = out["unaware_seconds"], out["aware_seconds"]
    out["speedup"] = round(ua / aw, 2) if ua and aw else None
    if ua is None and aw:
        # Plan-unaware never delivered (in most runs): at least the time it was given.
        p = {"step_seconds": 10.0, "max_steps": 30, "arrive_step": 0, **params}
        given = p["step_seconds"] * (p["max_steps"] + 1 - p["arrive_step"])
        out["speedup_at_least"] = round(given / aw, 2)
    out["goal_speedup"] = GOAL_SPEEDUP
    out["meets_goal"] = (out["speedup"] or out.get("speedup_at_least") or 0) >= GOAL_SPEEDUP
    out["paper"] = PAPER
    out["repeat"] = repeat
    out["params"] = {"relays": 4, "video_kbps": 480.0, "size_kb": 48.0, "step_seconds": 10.0, "time_scale": 10.0,
                     "max_steps": 30, "arrive_step": 0, **params, "seed": seed0, "bandwidth_kbps": 512}  # fmt: skip
    out["hops"] = out["params"]["relays"] + 1
    out["isolation"] = runs["aware"][0]["isolation"]
    out["plan_window"] = "never opened: paths mode has no plan; priority and push-out alone"
    out["runs"] = runs
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeat", type=int, default=3, help="runs per variant; the median is reported (default 3)")
    ap.add_argument("--isolation", choices=mission.ISOLATIONS, default="auto")
    ap.add_argument("--relays", type=int, default=4, help="relays in the chain (hops = relays + 1; default 4)")
    ap.add_argument("--video-kbps", type=float, default=480.0, help="background video rate (default 480)")
    ap.add_argument("--size-kb", type=float, default=48.0, help="picture size (default 48)")
    ap.add_argument("--step-seconds", type=float, default=10.0, help="emulated seconds per step (default 10)")
    ap.add_argument("--time-scale", type=float, default=10.0, help="emulated seconds per wall second (default 10)")
    ap.add_argument("--max-steps", type=int, default=30)
    ap.add_argument("--arrive-step", type=int, default=0, help="the UAV reaches its target at this step (default 0)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--keep", type=Path, help="write the topologies and run directories here instead of a temp dir")
    args = ap.parse_args(argv)
    if args.relays < 3:
        ap.error("--relays: at least 3 (a chain of at least four hops)")
    result = experiment(
        repeat=args.repeat, isolation=args.isolation, keep=args.keep, relays=args.relays, video_kbps=args.video_kbps,
        size_kb=args.size_kb, step_seconds=args.step_seconds, time_scale=args.time_scale, max_steps=args.max_steps,
        arrive_step=args.arrive_step, seed=args.seed,
    )  # fmt: skip
    if args.json:
        print(json.dumps(result))
        return 0
    p = result["params"]
    print(f"Mission picture ({p['size_kb']:g} kB) across {result['hops']} hops at 512 kbit/s, video "
          f"{p['video_kbps']:g} kbit/s from r{p['relays']} to home; {p['step_seconds']:g} s steps; "
          f"{result['isolation']} isolation; median of {result['repeat']}")  # fmt: skip
    print(f"{'middleware':12} {'seconds':>8} {'staleness':>10} {'paper':>6}  runs (s)")
    for label in ("unaware", "aware"):
        secs = ", ".join(str(r["seconds"]) for r in result["runs"][label])
        print(f"{label:12} {str(result[label + '_seconds']):>8} {str(result[label + '_staleness_steps']):>10} "
              f"{PAPER[label + '_seconds']:>6g}  {secs}  ({result[label + '_delivered_runs']} delivered)")  # fmt: skip
    if "speedup_at_least" in result:
        print(f"plan-unaware never delivered in most runs: speedup at least {result['speedup_at_least']}")
    print(f"speedup {result['speedup']} (goal >= {GOAL_SPEEDUP:g}): {'met' if result['meets_goal'] else 'NOT MET'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
