#!/usr/bin/env python3
"""Replanning modes side by side: isolated, share, joint (issue 13's evidence).

Runs the paper's four experiments, the corridor fault scenarios of tests/ (an abort, a
divert, a relay failure) and the held-out scenarios (topologies/heldout/: a home outage that
recovers, a UAV radio that dies for good, a relay cut while the UAVs are apart) under each
mode, in the simulator (default) or the emulator (``--emulator``, lockstep, process
isolation), and prints per run: mission length, total staleness, the number of wrong
diagnoses (an explanation naming a fault the scenario did not inject,
testbed/report/diagnoses.py) and of "unpredictable" for a teammate whose heard plan it
followed. ``--json`` prints one object.

    python scripts/replanning_evidence.py [--emulator] [--modes isolated,share,joint] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from agent.simulator import simulate  # noqa: E402
from testbed import constants  # noqa: E402
from testbed.model import topology  # noqa: E402
from testbed.report.diagnoses import audit  # noqa: E402

EXPERIMENTS = ["exp1-static-mule", "exp2-data-mule", "exp3-five-targets", "exp4-relay-failure"]
HELDOUT = ["home-outage", "uav-radio-dies", "relay-cut-apart"]
CORRIDOR = {  # as in tests/test_loop.py and tests/test_diagnosis.py
    "corridor-abort": {"step": 5, "abort": "u2"},
    "corridor-divert": {"step": 3, "divert": "u2", "to": [10, 2]},
    "corridor-relay-fails": {"step": 4, "fail": ["r2"]},
}


def scenario_files(tmp: Path) -> dict[str, Path]:
    files = {n: ROOT / "topologies" / f"{n}.yaml" for n in EXPERIMENTS}
    for name, event in CORRIDOR.items():
        data = _corridor_dict(event)
        data["name"] = name
        path = tmp / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        files[name] = path
    files.update({n: ROOT / "topologies" / "heldout" / f"{n}.yaml" for n in HELDOUT})
    return files


def _corridor_dict(event: dict) -> dict:
    """tests/corridor.py's layout, with one fault."""
    return {
        "name": "corridor",
        "map": {"width": 12, "height": 4, "spacing": 2},
        "radio": {"range": 4.0},
        "home": {"name": "base", "pos": [0, 0]},
        "relays": [{"name": "r1", "pos": [4, 0]}, {"name": "r2", "pos": [8, 0]}],
        "uavs": [{"name": "u1"}, {"name": "u2"}],
        "targets": [{"name": "t1", "pos": [12, 0]}, {"name": "t2", "pos": [12, 4]}, {"name": "t3", "pos": [6, 4]}],
        "clock": {"max_steps": 20},
        "events": [event],
    }


def run_sim(file: Path, mode: str) -> dict:
    topo = topology.load(file)
    t0 = time.process_time()
    r = simulate(topo, replanning=mode)
    a = audit(topo, r.logs, r.paths)
    return {"failed": r.failed, "mission_length": r.mission_length, "total_staleness": r.total_staleness,
            "wrong": list(a.wrong), "unpredictable_followed": list(a.unpredictable_followed),
            "diagnoses": a.diagnoses, "cpu_s": round(time.process_time() - t0, 2)}


def run_emulator(file: Path, mode: str, out: Path) -> dict:
    from testbed.run import mission

    topo = topology.load(file)
    t0 = time.monotonic()
    res = mission.run(file, "aware", "process", out, replanning=mode)
    logs = {u: [json.loads(line) for line in (out / "nodes" / f"{u}.jsonl").read_text().splitlines()]
            for u in topo.uav_names}
    a = audit(topo, logs, res["tracks"])
    return {"failed": res["failed"], "mission_length": res["mission_length"], "total_staleness": res["total_staleness"],
            "wrong": list(a.wrong), "unpredictable_followed": list(a.unpredictable_followed),
            "diagnoses": a.diagnoses, "wall_s": round(time.monotonic() - t0, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--emulator", action="store_true", help="run in the emulator (lockstep, process isolation)")
    ap.add_argument("--modes", default=",".join(constants.REPLANNING), help="comma-separated replanning modes")
    ap.add_argument("--only", default="", help="comma-separated scenario names (default: all)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    modes = args.modes.split(",")
    rows = []
    with tempfile.TemporaryDirectory(prefix="replanning-") as tmp:
        files = scenario_files(Path(tmp))
        names = [n for n in files if not args.only or n in args.only.split(",")]
        for name in names:
            for mode in modes:
                if args.emulator:
                    row = run_emulator(files[name], mode, Path(tmp) / f"{name}-{mode}")
                else:
                    row = run_sim(files[name], mode)
                row = {"scenario": name, "mode": mode, **row}
                rows.append(row)
                if not args.json:
                    print(f"{name:22s} {mode:9s} length {row['mission_length']!s:>4} staleness {row['total_staleness']!s:>4} "
                          f"wrong {len(row['wrong'])} {row['wrong'] or ''} unpredictable-followed "
                          f"{len(row['unpredictable_followed'])} diagnoses {row['diagnoses']}", flush=True)
    if args.json:
        print(json.dumps({"world": "emulator" if args.emulator else "simulator", "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
