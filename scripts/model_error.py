#!/usr/bin/env python3
"""How far the reasoning's network model is from the emulator, on the tracks actually flown.

A run's plan and its execution differ for two reasons: the network is slower (or faster)
than the model says, and the agents then fly differently (they replan, diagnose, wait).
This separates the first from the second. For each run directory it replays the UAVs'
executed tracks (results.json ``tracks``) through the world model (testbed/model/world.py,
the rules asp/capacity.lp and asp/airtime.lp apply; the scenario's events included) and
sets the step each picture reached home in the model beside the step it reached home in
the emulator:
``late`` is executed minus model, in steps (positive: the network was slower than the
model). Per run: both missions' length and staleness, and whether they agree within the
capacity goal's tolerance (1 step, 2 staleness); over all runs: the mean absolute and the
mean signed error per picture.

    python scripts/model_error.py RUN_DIR [RUN_DIR ...] [--network capacity|instant] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts.bandwidth_sweep import within  # the capacity goal's tolerance, one definition
from testbed.errors import InputError, TestbedError
from testbed.files import read_json


def compare(results: dict[str, Any], topo: Any, network: str | None = None) -> dict[str, Any]:
    """One run: the model's figures on the executed tracks beside the executed ones."""
    from testbed.model import world

    tracks = results.get("tracks")
    if not isinstance(tracks, dict) or not tracks:
        raise InputError("results.json has no tracks (the run failed before its UAVs flew?)")
    try:
        model = world.replay(topo, {u: [tuple(p) for p in t] for u, t in tracks.items()}, "network", network=network)
    except (ValueError, TypeError, KeyError) as err:
        raise InputError(f"results.json's tracks do not fit topology.yaml: {err}") from None
    pictures: dict[str, dict[str, Any]] = {}
    for name, row in sorted((results.get("targets") or {}).items()):
        executed, modelled = row.get("received_step"), model.targets.get(name, {}).get("received_step")
        late = executed - modelled if executed is not None and modelled is not None else None
        pictures[name] = {"executed": executed, "model": modelled, "late": late}
    executed = (results.get("mission_length"), results.get("total_staleness"))
    modelled = (model.mission_length, model.total_staleness)
    # None when the model delivers no whole mission on these tracks (nothing to compare).
    agree = within({"planned": list(modelled), "executed": None if None in executed else list(executed)})
    return {"executed": list(executed), "model": list(modelled), "agree": agree, "pictures": pictures}


def summary(rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    lates = [p["late"] for r in rows.values() for p in r["pictures"].values() if p["late"] is not None]
    unmatched = sum(p["late"] is None for r in rows.values() for p in r["pictures"].values())
    return {"runs": len(rows), "agree": sum(bool(r["agree"]) for r in rows.values()), "pictures": len(lates),
            "mean_abs_late": round(sum(abs(x) for x in lates) / len(lates), 3) if lates else None,
            "mean_late": round(sum(lates) / len(lates), 3) if lates else None,
            "unmatched": unmatched}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", type=Path, nargs="+", help="run directories (each holds results.json, topology.yaml)")
    ap.add_argument("--network", choices=("capacity", "instant"),
                    help="the model to replay with (default: each scenario's planner.network)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    from testbed.model.topology import load

    rows: dict[str, dict[str, Any]] = {}
    try:
        for run in args.run_dirs:
            results = read_json(run / "results.json", "results file")
            try:
                rows[str(run)] = compare(results, load(run / "topology.yaml"), args.network)
            except InputError as err:
                raise InputError(f"{run}: {err}") from None
    except TestbedError as err:
        print(f"model_error: {err}", file=sys.stderr)
        return 2
    total = summary(rows)
    if args.json:
        print(json.dumps({"network": args.network, "runs": rows, "summary": total}, indent=1))
        return 0
    for run, r in rows.items():
        late = " ".join(f"{t}:{p['late']:+d}" if p["late"] is not None else f"{t}:?" for t, p in r["pictures"].items())
        print(f"{run}  executed {_pair(r['executed'])}  model {_pair(r['model'])}  "
              f"{'agree' if r['agree'] else 'DIFFER'}  late {late}")
    print(f"{total['agree']} of {total['runs']} runs agree within 1 step and 2 staleness; "
          f"per picture (executed - model, steps): mean {total['mean_late']}, mean absolute {total['mean_abs_late']}"
          f" over {total['pictures']}" + (f", {total['unmatched']} unmatched" if total["unmatched"] else ""))
    return 0


def _pair(p: list[int | None]) -> str:
    return "failed" if None in p else f"{p[0]}/{p[1]}"


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # piped into `head` and the reader left: not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(0)
