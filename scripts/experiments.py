#!/usr/bin/env python3
"""The paper's four experiments x strategies, through the batch runner; a markdown table.

    python scripts/experiments.py [--out DIR] [--workers N] [--repeat N] [--strategies aware,unaware]

Runs topologies/exp1..exp4 (see their descriptions) headless, writes DIR as `testbed batch`
does (run directories, results.csv, results.json, performance.png), and prints per
experiment and strategy the executed mission length and total staleness beside the plan's,
then aware against unaware with the paper's claims: mission length reduced by up to 30 %,
total staleness by 50-100 %, the network-aware strategy always superior.
Exit 0 when every run completed its mission, 1 if any failed, 2 for bad input.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from testbed.errors import TestbedError
from testbed.report import summary
from testbed.run import batch

EXPERIMENTS = (
    ("Exp-1", "exp1-static-mule.yaml", "a parked UAV bridges the other to the relays"),
    ("Exp-2", "exp2-data-mule.yaml", "Example Instance 1: one UAV becomes a data mule"),
    ("Exp-3", "exp3-five-targets.yaml", "Exp-2 with five targets"),
    ("Exp-4", "exp4-relay-failure.yaml", "Example Instance 2: r5, r6, r7 fail at step 6"),
)
PAPER = "paper: mission length reduced by up to 30 %, total staleness by 50-100 %, network-aware always superior"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=None, help="batch directory (default runs/experiments-<time>)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--repeat", type=int, default=1)
    p.add_argument("--strategies", default="aware,unaware")
    p.add_argument("--isolation", default="auto", choices=batch.ISOLATIONS)
    p.add_argument("--topologies", default=str(REPO / "topologies"), help="directory of the exp*.yaml files")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else REPO / "runs" / f"experiments-{time.strftime('%Y%m%d-%H%M%S')}"
    files = [str(Path(args.topologies) / f) for _, f, _ in EXPERIMENTS]
    started = time.monotonic()
    try:
        result = batch.run_batch(files, args.strategies, args.repeat, args.workers, out, args.isolation,
                                 on_result=_progress)
    except TestbedError as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if (out / "results.json").is_file():  # the runs that finished, the others marked interrupted
            print(markdown(batch.read_results(out / "results.json")))
        print("experiments: interrupted", file=sys.stderr)
        return 130
    print(markdown(result.rows))
    print(f"{len(result.rows)} runs in {time.monotonic() - started:.0f} s; results in {out}", file=sys.stderr)
    return 1 if result.failed else 0


def _progress(row: dict, done: int, total: int) -> None:
    state = "FAILED" if row["failed"] else f"length {row['mission_length']}, staleness {row['total_staleness']}"
    print(f"[{done}/{total}] {row['scenario']} {row['strategy']} r{row['repeat']}: {state}", file=sys.stderr, flush=True)


def _fmt(stat: summary.Stat | None) -> str:
    if stat is None:
        return "failed"
    mean = f"{stat.mean:.1f}".removesuffix(".0")
    return mean if stat.min == stat.max else f"{mean} ({stat.min:g}-{stat.max:g})"


def markdown(rows: list[dict]) -> str:
    names = {f.removesuffix(".yaml"): (label, what) for label, f, what in EXPERIMENTS}
    groups = summary.summarize(rows)
    lines = [
        "| experiment | strategy | mission length | planned | total staleness | planned | failed runs |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for s in groups:
        label = names.get(s["scenario"], (s["scenario"], ""))[0]
        lines.append(f"| {label} ({s['scenario']}) | {s['strategy']} | {_fmt(s['mission_length'])} | "
                     f"{_d(s['planned_mission_length'])} | {_fmt(s['total_staleness'])} | "
                     f"{_d(s['planned_total_staleness'])} | {s['failed']}/{s['runs']} |")
    by = {(s["scenario"], s["strategy"]): s for s in groups}
    comparison = ["", "| experiment | mission length: aware vs unaware | total staleness: aware vs unaware | aware superior |",
                  "|---|---:|---:|---|"]
    for scenario in dict.fromkeys(s["scenario"] for s in groups):
        a, u = by.get((scenario, "aware")), by.get((scenario, "unaware"))
        if a is None or u is None:
            continue
        label = names.get(scenario, (scenario, ""))[0]
        ml = _change(a["mission_length"], u["mission_length"])
        ts = _change(a["total_staleness"], u["total_staleness"])
        superior = "?"
        if a["mission_length"] and u["mission_length"]:
            superior = "yes" if (a["mission_length"].mean <= u["mission_length"].mean
                                 and a["total_staleness"].mean < u["total_staleness"].mean) else "no"
        elif a["mission_length"] and not u["mission_length"]:
            superior = "yes (unaware failed)"
        elif not a["mission_length"]:
            superior = "no (aware failed)"
        comparison.append(f"| {label} | {ml} | {ts} | {superior} |")
    if len(comparison) > 3:
        lines += comparison + ["", PAPER]
    return "\n".join(lines)


def _change(aware: summary.Stat | None, unaware: summary.Stat | None) -> str:
    if aware is None or unaware is None:
        return "-"
    if unaware.mean == 0:
        return f"{aware.mean:g} vs {unaware.mean:g}"
    pct = 100.0 * (unaware.mean - aware.mean) / unaware.mean
    return f"{aware.mean:g} vs {unaware.mean:g} ({-pct:+.0f} %)"


def _d(v: object) -> str:
    return "-" if v is None else str(v)


if __name__ == "__main__":
    sys.exit(main())
