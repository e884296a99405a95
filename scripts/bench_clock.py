#!/usr/bin/env python3
"""Benchmarks of virtual time (lockstep); prints a table, or one JSON object with --json.

Figures (issue 12, "Benchmark"):

* ``identical_under_load``: exp2 and exp4 with agents (aware), each run idle and again beside
  ``2 x cores`` CPU-bound processes (bounded in time, always stopped): true when every pair
  agrees in its metrics and in every node's events (all fields but wall-clock durations).
* ``batch_seconds``: ``testbed batch topologies/exp*.yaml --strategies aware,unaware
  --workers 1``, wall seconds. Goal <= 60 s on 2 cores.
* ``wall_per_emulated_s``: for 25, 100 and 250 radios (home, relays in a grid mesh, 2 UAVs;
  the scenario format's default routing timers), wall seconds per emulated second until
  routing has converged (every node has a route to every other), with ``converged_250`` and
  the nodes' memory (RSS, USS, PSS; goal RSS <= 40 MB each) at 250.
* ``goodput_one_hop_pct``: one 48 kB picture over one hop at 2048 kbit/s in the emulator
  beside the simulated protocol's figure (``scripts/bench_transfer.py``). Goal: within 0.5
  points.

``--only NAME`` runs one figure (identical, batch, scale, goodput); ``--radios 25,100`` the
scale sizes. Traffic goes only to loopback and to the namespaces the runs create.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from testbed.emu import protocol
from testbed.emu.eventlog import comparable, read

if TYPE_CHECKING:
    from testbed.model.topology import Topology
    from testbed.run.harness import Harness

BURN_S = 600  # the burners' own deadline; they are stopped as soon as the run ends
SCALE_TOPOLOGY = """\
name: mesh-{n}
seed: 1
map: {{width: {w}, height: {h}, spacing: 3}}
radio: {{range: 4.5}}
home: {{name: base, pos: [0, 0]}}
relays:
{relays}
uavs:
  - {{name: u1, start: [0, 0]}}
  - {{name: u2, start: [{w}, {h}]}}
targets:
  - {{name: t1, pos: [{w}, 0]}}
clock: {{step_seconds: 1.0, max_steps: 1000}}
"""


@contextlib.contextmanager
def burning(n: int | None = None) -> Iterator[None]:
    n = n if n is not None else 2 * (os.cpu_count() or 1)
    code = f"import time\nend = time.monotonic() + {BURN_S}\nwhile time.monotonic() < end: pass"
    procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def _logs(run_dir: Path) -> dict[str, list[dict]]:
    return {p.stem: [comparable(e) for e in read(p)] for p in sorted((run_dir / "nodes").glob("*.jsonl"))}


def _outcome(results: dict) -> tuple:
    return results["failed"], results["mission_length"], results["total_staleness"], json.dumps(results["tracks"])


def identical_under_load(scenarios=("exp2-data-mule", "exp4-relay-failure")) -> dict:
    from testbed.run import mission

    out: dict = {"runs": {}}
    with tempfile.TemporaryDirectory(prefix="tb-bench-clock-") as tmp:
        for name in scenarios:
            topo = ROOT / "topologies" / f"{name}.yaml"
            t0 = time.monotonic()
            idle = mission.run(topo, "aware", "auto", Path(tmp) / f"{name}-idle")
            t1 = time.monotonic()
            with burning():
                loaded = mission.run(topo, "aware", "auto", Path(tmp) / f"{name}-loaded")
            t2 = time.monotonic()
            same_logs = _logs(Path(tmp) / f"{name}-idle") == _logs(Path(tmp) / f"{name}-loaded")
            out["runs"][name] = {
                "idle": [idle["mission_length"], idle["total_staleness"]],
                "loaded": [loaded["mission_length"], loaded["total_staleness"]],
                "same_metrics": _outcome(idle) == _outcome(loaded),
                "same_events": same_logs,
                "wall_s_idle": round(t1 - t0, 1),
                "wall_s_loaded": round(t2 - t1, 1),
                "isolation": idle["isolation"],
            }
    out["burners"] = 2 * (os.cpu_count() or 1)
    out["identical_under_load"] = all(r["same_metrics"] and r["same_events"] for r in out["runs"].values())
    return out


def batch_seconds() -> dict:
    files = sorted(str(p) for p in (ROOT / "topologies").glob("exp*.yaml"))
    with tempfile.TemporaryDirectory(prefix="tb-bench-batch-") as tmp:
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, "-m", "testbed", "batch", *files, "--strategies", "aware,unaware",
                               "--workers", "1", "--out", str(Path(tmp) / "b")], cwd=ROOT, capture_output=True, text=True)
        seconds = time.monotonic() - t0
        rows = json.loads((Path(tmp) / "b" / "results.json").read_text())["runs"] if proc.returncode in (0, 1) else []
    return {"batch_seconds": round(seconds, 1), "runs": len(rows), "exit_status": proc.returncode,
            "goal_s": 60, "meets_goal": seconds <= 60 and proc.returncode == 0}


def _grid(n_radios: int) -> tuple[str, int, int]:
    """A grid of relays 3 apart, range 4.5 (each linked to its 8 neighbours), plus home and 2 UAVs."""
    relays = n_radios - 3
    side = 1
    while side * side < relays + 1:
        side += 1
    cells = [(3 * (i % side), 3 * (i // side)) for i in range(relays + 1) if i]  # (0, 0) is home's
    text = "\n".join(f"  - {{name: r{i:03d}, pos: [{x}, {y}]}}" for i, (x, y) in enumerate(cells))
    w, h = 3 * (side - 1), 3 * max(c[1] // 3 for c in cells)
    return text, w, h



def apply_start_state(hs: Harness, topo: Topology) -> None:
    """Step 0's state (every radio up, UAVs at their starts) in the broker and every node."""
    positions = {**topo.fixed_positions, **topo.uav_starts}
    hs.broker.ask(protocol.AirState(0, positions, {n: True for n in topo.radios}, ack=True), protocol.Stated, 120)
    for name, child in hs.nodes.items():
        child.send(protocol.NodeState(0, 0.0, True, topo.uav_starts.get(name), ack=True))
    for child in hs.nodes.values():
        child.expect(protocol.Stated, 120)


def memory_by_role(hs: Harness, topo: Topology) -> dict[str, dict]:
    """Memory of the relays apart from home and the UAVs (forked with clingo and Pillow)."""
    reasoning = {topo.home.name, *topo.uav_names}
    return {
        "relays": _memory([c.proc.pid for n, c in hs.nodes.items() if n not in reasoning]),
        "home and UAVs": _memory([c.proc.pid for n, c in hs.nodes.items() if n in reasoning]),
    }

def _memory(pids: list[int]) -> dict:
    """Mean and max RSS, USS and PSS in MB over the processes ``pids``."""
    import psutil

    rss, uss, pss = [], [], []
    for pid in pids:
        try:
            m = psutil.Process(pid).memory_full_info()
        except (psutil.Error, OSError):
            continue
        rss.append(m.rss / 2**20)
        uss.append(m.uss / 2**20)
        pss.append(getattr(m, "pss", 0) / 2**20)
    return {"nodes": len(rss), "rss_mb_mean": round(statistics.mean(rss), 1), "rss_mb_max": round(max(rss), 1),
            "uss_mb_mean": round(statistics.mean(uss), 1), "uss_mb_max": round(max(uss), 1),
            "pss_mb_mean": round(statistics.mean(pss), 1), "pss_mb_max": round(max(pss), 1)}


def measure_radios(n_radios: int, isolation: str = "process", max_emulated_s: float = 60.0,
                   keep: Path | None = None) -> dict:
    """Start the run, then run lockstep phases of one emulated second until every node has a
    route to every other; wall seconds per emulated second over those phases."""
    from testbed.model import topology
    from testbed.run.harness import Harness

    relays, w, h = _grid(n_radios)
    with tempfile.TemporaryDirectory(prefix="tb-bench-scale-") as tmp:
        work = keep if keep is not None else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        topo_file = work / f"mesh-{n_radios}.yaml"
        topo_file.write_text(SCALE_TOPOLOGY.format(n=n_radios, w=w, h=h, relays=relays))
        topo = topology.load(topo_file)
        radios = list(topo.radios)
        t_start = time.monotonic()
        with Harness(topo, topo_file, work / "run", isolation=isolation, agents=False) as hs:
            start_s = time.monotonic() - t_start
            assert hs.broker is not None
            apply_start_state(hs, topo)
            t, phase_wall, converged, full = 0.0, 0.0, None, 0
            while t < max_emulated_s:
                w0 = time.monotonic()
                hs.broker.send(protocol.Run(0, t, t + 1.0, radios))
                hs.broker.expect(protocol.Ran, 3600)
                phase_wall += time.monotonic() - w0
                t += 1.0
                reports = {n: c.ask(protocol.GetReport(t), protocol.Report, 120).report for n, c in hs.nodes.items()}
                full = sum(len(r["routes"]) == len(radios) - 1 for r in reports.values())
                if full == len(radios):
                    converged = t
                    break
            memory = _memory([c.proc.pid for c in hs.nodes.values()])
            by_role = memory_by_role(hs, topo)
            stats = hs.broker.ask(protocol.GetStats(), protocol.Stats, 120).stats
            isolation_used = hs.isolation_used
    return {
        "radios": n_radios,
        "isolation": isolation_used,
        "start_s": round(start_s, 2),
        "converged": converged is not None,
        "convergence_emulated_s": converged,
        "converged_nodes": full,
        "emulated_s": t,
        "wall_s": round(phase_wall, 2),
        "wall_per_emulated_s": round(phase_wall / t, 3),
        "windows": stats["lockstep"]["windows"],
        "resends": stats["lockstep"]["resends"],
        "kernel_dropped": stats["global"]["kernel_dropped"],
        "frames": stats["global"]["frames"],
        "memory": memory,
        "memory_by_role": by_role,
    }


def goodput(repeat: int = 3) -> dict:
    import bench_transfer

    sim = [bench_transfer.one_transfer(48.0, 2048, 0.0, 5.0, seed)["goodput"] for seed in range(10)]
    emu = bench_transfer.emulator_rows(48.0, 5.0, repeat, "auto", 10.0, bandwidths=(2048,))
    emu_0 = next(r for r in emu if r["loss"] == 0.0)
    sim_pct, emu_pct = 100 * statistics.mean(sim), 100 * emu_0["goodput_median"]
    return {"goodput_one_hop_pct": round(emu_pct, 2), "simulated_pct": round(sim_pct, 2),
            "difference_points": round(emu_pct - sim_pct, 2), "meets_goal": abs(emu_pct - sim_pct) <= 0.5,
            "emulator_runs": emu_0["goodput_runs"], "time_scale": 10.0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--only", choices=("identical", "batch", "scale", "goodput"), help="run one figure")
    p.add_argument("--radios", default="25,100,250", help="scale sizes, comma separated (default %(default)s)")
    p.add_argument("--isolation", choices=("process", "netns", "auto"), default="process", help="for the scale runs")
    args = p.parse_args(argv)
    want = {args.only} if args.only else {"identical", "batch", "scale", "goodput"}
    out: dict = {"machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]},
                 "date": time.strftime("%Y-%m-%d")}
    if "identical" in want:
        out["identical"] = identical_under_load()
        out["identical_under_load"] = out["identical"]["identical_under_load"]
    if "batch" in want:
        out["batch"] = batch_seconds()
        out["batch_seconds"] = out["batch"]["batch_seconds"]
    if "scale" in want:
        sizes = [int(x) for x in args.radios.split(",")]
        out["scale"] = [measure_radios(n, args.isolation) for n in sizes]
        out["wall_per_emulated_s"] = {str(r["radios"]): r["wall_per_emulated_s"] for r in out["scale"]}
        big = next((r for r in out["scale"] if r["radios"] == 250), None)
        if big is not None:
            out["converged_250"] = big["converged"]
    if "goodput" in want:
        out["goodput"] = goodput()
        out["goodput_one_hop_pct"] = out["goodput"]["goodput_one_hop_pct"]
    if args.json:
        print(json.dumps(out))
        return 0
    _print(out)
    return 0


def _print(out: dict) -> None:
    if "identical" in out:
        print(f"identical under load ({out['identical']['burners']} burners): {out['identical_under_load']}")
        for name, r in out["identical"]["runs"].items():
            print(f"  {name}: idle {r['idle']} in {r['wall_s_idle']} s, loaded {r['loaded']} in {r['wall_s_loaded']} s,"
                  f" same metrics {r['same_metrics']}, same events {r['same_events']}")
    if "batch" in out:
        b = out["batch"]
        print(f"batch of the four experiments x aware,unaware, --workers 1: {b['batch_seconds']} s (goal <= 60)")
    if "scale" in out:
        print(f"{'radios':>6} {'start s':>8} {'converged at':>12} {'wall/emu s':>10} {'windows':>8} {'RSS mean':>8} "
              f"{'RSS max':>8} {'USS':>5}")
        for r in out["scale"]:
            m = r["memory"]
            conv = f"{r['convergence_emulated_s']:.0f} s" if r["converged"] else f"no ({r['converged_nodes']})"
            print(f"{r['radios']:>6} {r['start_s']:>8} {conv:>12} {r['wall_per_emulated_s']:>10} {r['windows']:>8} "
                  f"{m['rss_mb_mean']:>8} {m['rss_mb_max']:>8} {m['uss_mb_mean']:>5}")
    if "goodput" in out:
        g = out["goodput"]
        print(f"one-hop goodput at 2048 kbit/s: emulator {g['goodput_one_hop_pct']} %, simulated {g['simulated_pct']} %"
              f" ({g['difference_points']:+} points; goal within 0.5)")


if __name__ == "__main__":
    raise SystemExit(main())
