#!/usr/bin/env python3
"""Do fault-free missions of any shape execute their plan? A sweep over generated scenarios.

For each size class below, ``--per-class`` scenarios (``testbed.model.generate``, seeds 100,
101, ...) are run through the emulator with agents (aware), and their deviations from the
plan are listed (:func:`testbed.report.compare.deviations`): the figure is the share of runs
whose plan held exactly (metrics, tracks, no diagnosis). ``--baselines`` also runs unaware and
optimistic and counts how many complete. ``--json`` prints one object.

    python scripts/plans_hold.py [--per-class 25] [--classes 5] [--baselines] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from testbed.errors import TestbedError
from testbed.model import generate
from testbed.report.compare import deviations
from testbed.run import mission

CLASSES = {
    "2 UAVs, 2 targets, 1 relay, 8x8, 4 moves, blocked, random starts, unusual names": generate.Params(
        uavs=2, targets=2, relays=1, width=8, height=8, moves=4, blocked=0.1, range=4.0, starts="random",
        name_style="unusual"),
    "3 UAVs, 3 targets, 2 relays, 10x8, 8 moves, random starts": generate.Params(
        uavs=3, targets=3, relays=2, width=10, height=8, moves=8, range=4.0, starts="random"),
    "4 UAVs, 3 targets, no relay, 8x8, 4 moves, blocked, random starts": generate.Params(
        uavs=4, targets=3, relays=0, width=8, height=8, moves=4, blocked=0.1, range=4.0, starts="random"),
    "2 UAVs, 3 targets, 3 relays, 12x10, 8 moves, blocked, unusual names": generate.Params(
        uavs=2, targets=3, relays=3, width=12, height=10, moves=8, blocked=0.15, range=4.0, name_style="unusual"),
    "3 UAVs, 5 targets, 4 relays, 20x20, 4 moves, random starts": generate.Params(
        uavs=3, targets=5, relays=4, width=20, height=20, moves=4, range=7.0, starts="random"),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=25, help="scenarios per size class (default 25)")
    ap.add_argument("--baselines", action="store_true", help="also run unaware and optimistic")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--classes", default=None,
                    help="size classes to run, 1-based and comma separated (default all; seeds stay per class)")
    args = ap.parse_args(argv)
    try:
        picked = {int(c) for c in args.classes.split(",")} if args.classes else set(range(1, len(CLASSES) + 1))
    except ValueError:
        picked = {0}
    if not picked <= set(range(1, len(CLASSES) + 1)):
        print(f"plans_hold: --classes: expected numbers from 1 to {len(CLASSES)}, got {args.classes!r}", file=sys.stderr)
        return 2
    out = {"classes": {}, "date": time.strftime("%Y-%m-%d"), "per_class": args.per_class}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="tb-plans-hold-") as tmp:
        for k, (label, params) in enumerate(CLASSES.items()):
            if k + 1 not in picked:
                continue
            rows = []
            for data in generate.generate(params, args.per_class, seed=100 + k)[0]:
                path = Path(tmp) / f"{data['name']}.yaml"
                path.write_text(yaml.safe_dump(data, sort_keys=False))
                run = Path(tmp) / f"run-{data['name']}"
                try:
                    mission.run(path, "aware", "auto", run)
                    row = {"scenario": data["name"], "deviations": deviations(run)}
                except TestbedError as err:  # a run that could not go on is a deviation, said as such
                    row = {"scenario": data["name"], "deviations": [f"run error: {err}"]}
                print(f"plans_hold: {data['name']}: {'; '.join(row['deviations']) or 'held'}", file=sys.stderr, flush=True)
                if args.baselines:
                    for strategy in ("unaware", "optimistic"):
                        try:
                            r = mission.run(path, strategy, "auto", Path(tmp) / f"run-{data['name']}-{strategy}")
                            row[strategy] = "completed" if not r["failed"] else f"failed: {r['error']}"
                        except TestbedError as err:
                            row[strategy] = f"run error: {err}"
                rows.append(row)
            held = sum(not r["deviations"] for r in rows)
            out["classes"][label] = {"runs": len(rows), "held": held,
                                     "deviating": [r for r in rows if r["deviations"]],
                                     **({"baselines_completed": sum(r[s] == "completed" for r in rows
                                                                    for s in ("unaware", "optimistic"))}
                                        if args.baselines else {})}
    runs = sum(c["runs"] for c in out["classes"].values())
    held = sum(c["held"] for c in out["classes"].values())
    out.update(runs=runs, held=held, held_share=round(held / runs, 4) if runs else None,
               wall_s=round(time.monotonic() - started, 1))
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"fault-free generated missions with agents (aware): the plan held in {held} of {runs} runs")
    for label, c in out["classes"].items():
        extra = f", baselines completed {c['baselines_completed']}/{2 * c['runs']}" if args.baselines else ""
        print(f"  {label}: {c['held']}/{c['runs']}{extra}")
        for r in c["deviating"]:
            print(f"    {r['scenario']}: {'; '.join(r['deviations'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
