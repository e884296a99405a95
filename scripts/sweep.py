#!/usr/bin/env python3
"""The paper's claim on generated scenarios: is network-aware always superior?

    python scripts/sweep.py [--per-class N] [--seed S] [--workers 2] [--cluster ADDRESS] [--out DIR] [--json]

Generates N scenarios of each size class in :data:`CLASSES` (2-4 UAVs, 3-8 targets, with
and without faults; small maps keep every plan and replan short: the README gives the
measured time), runs them under aware and unaware as ``testbed batch`` does (locally with
--workers, or on a Dask cluster with --cluster), which writes results, summary.json/csv and
the plots into DIR/batch, and prints a markdown table per size class: the paired gains of
aware over unaware with their 95 % bootstrap CIs, the fraction of scenarios where aware is
better, equal, worse, and where the claim holds (aware no worse in mission length and in
staleness). Failed runs are listed with their reasons. --json prints the figures as JSON.
``--summarize DIR`` runs nothing: it recomputes the statistics, figures and table of DIR.
Exit 0 when every run completed its mission, 1 if any failed, 2 for bad input.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import yaml

from testbed import files
from testbed.errors import TestbedError
from testbed.model import generate, topology
from testbed.run import batch

# Small maps and short ranges keep every plan and replan within seconds (measured: see the
# README's sweep); each class differs from the others in team, targets or faults.
CLASSES = (
    generate.Params(uavs=2, targets=3, relays=2, width=10, height=10, range=4.0),
    generate.Params(uavs=2, targets=3, relays=2, width=10, height=10, range=4.0, faults=1),
    generate.Params(uavs=3, targets=5, relays=1, width=8, height=8, range=3.0, faults=1),
    generate.Params(uavs=4, targets=6, relays=1, width=8, height=8, range=3.0),
    generate.Params(uavs=2, targets=8, relays=1, width=8, height=8, range=3.0, faults=1),
)
CLAIM = "paper: network-aware always superior (mission length -30 %, staleness -50 to -100 %)"


def write_scenarios(out: Path, per_class: int, seed: int) -> tuple[list[str], dict[str, int]]:
    """``per_class`` files of every class under out/<class>/, each class from its own seed."""
    paths, replaced = [], {}
    for k, params in enumerate(CLASSES):
        scenarios, n = generate.generate(params, per_class, seed * 100 + k)
        replaced[params.label()] = n
        for data in scenarios:
            path = out / params.label() / f"{data['name']}.yaml"
            topology.parse(data, str(path))  # every file written is valid
            files.write_bytes(path, yaml.safe_dump(data, sort_keys=False, default_flow_style=None).encode())
            paths.append(str(path))
    return paths, replaced


def _ci(stat: dict[str, Any] | None, pct: bool = False) -> str:
    if stat is None:
        return "-"
    f = (lambda v: f"{100 * v:.0f} %") if pct else (lambda v: f"{v:.2f}")
    return f"{f(stat['mean'])} [{f(stat['ci95'][0])}, {f(stat['ci95'][1])}]"


def _frac(block: dict[str, Any]) -> str:
    p = block.get("sign_test_p")
    return "/".join(f"{block[k]['count']}" for k in ("better", "equal", "worse")) + ("" if p is None else f" (p {p:.1g})")


def _pct(share: dict[str, Any]) -> str:
    return "-" if share["fraction"] is None else f"{100 * share['fraction']:.1f} %"


def markdown(summary: dict[str, Any], baseline: str = "unaware") -> str:
    lines = [
        f"aware against {baseline}: gain = {baseline} - aware per scenario (steps; > 0: aware better), "
        "mean [95 % bootstrap CI]; better/equal/worse: scenarios (p: exact two-sided sign test); claim: aware no worse on both metrics "
        "(strictly: and better on one)",
        "",
        "| size class | scenarios | paired | not proven optimal | length gain | length rel. | length b/e/w "
        "| staleness gain | staleness rel. | staleness b/e/w | claim holds | strictly |",
        "|---|---:|---:|---:|---|---|---|---|---|---|---:|---:|",
    ]
    for g in summary["gains"]:
        if g["baseline"] != baseline:
            continue
        ml, ts = g["mission_length"], g["total_staleness"]
        lines.append(
            f"| {g['group']} | {g['scenarios'] + g['not_proven_optimal']['scenarios']} | {g['paired']} "
            f"| {g['not_proven_optimal']['scenarios']} | {_ci(ml['gain'])} | {_ci(ml['relative_gain'], True)} | {_frac(ml)} "
            f"| {_ci(ts['gain'])} | {_ci(ts['relative_gain'], True)} | {_frac(ts)} "
            f"| {_pct(g['claim']['holds'])} | {_pct(g['claim']['strictly'])} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--per-class", type=int, default=40, help="scenarios per size class (default 40: 200 in all)")
    p.add_argument("--seed", type=int, default=16)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--cluster", default=None, metavar="ADDRESS", help="a Dask scheduler to run the missions on")
    p.add_argument("--isolation", default="auto", choices=batch.ISOLATIONS)
    p.add_argument("--out", default=None, help="directory (default runs/sweep-<time>); must not exist or be empty")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--docs", default=None, metavar="DIR",
                   help="also copy the table, the summaries and the figures to DIR as sweep-* (the documentation's copy)")
    p.add_argument("--summarize", default=None, metavar="DIR",
                   help="runs nothing: recompute the statistics, figures and table of the sweep in DIR")
    args = p.parse_args(argv)
    if args.summarize:
        status = resummarize(Path(args.summarize), args.json)
        if args.docs and status != 2:
            publish(Path(args.summarize), Path(args.docs))
        return status
    if args.per_class < 1 or args.workers < 1:
        print("sweep: --per-class and --workers are whole numbers >= 1", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else REPO / "runs" / f"sweep-{time.strftime('%Y%m%d-%H%M%S')}"
    try:
        batch.check_out(out)
    except TestbedError as err:
        print(f"sweep: {err}", file=sys.stderr)
        return 2
    started = time.monotonic()
    paths, replaced = write_scenarios(out / "scenarios", args.per_class, args.seed)
    generated = time.monotonic() - started

    def progress(row: dict[str, Any], done: int, total: int) -> None:
        state = "FAILED: " + (row["error"] or "mission incomplete") if row["failed"] else \
            f"length {row['mission_length']}, staleness {row['total_staleness']}"
        print(f"[{done}/{total} {time.monotonic() - started:6.0f} s] {Path(row['run_dir']).name}: {state}",
              file=sys.stderr, flush=True)

    try:
        result = batch.run_batch(paths, "aware,unaware", 1, args.workers, out / "batch", args.isolation,
                                 on_result=progress, cluster=args.cluster)
    except TestbedError as err:
        print(f"sweep: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sweep: interrupted", file=sys.stderr)
        return 130
    took = time.monotonic() - started
    summary = json.loads((out / "batch" / "summary.json").read_text())
    walls = [r["wall_seconds"] for r in result.rows if r["wall_seconds"] is not None]
    figures = {
        "scenarios": len(paths), "runs": len(result.rows), "failed_runs": result.failed,
        "classes": [c.label() for c in CLASSES], "replaced_draws": replaced,
        "seconds": round(took, 1), "generate_seconds": round(generated, 2),
        "mission_wall_seconds_mean": round(sum(walls) / len(walls), 2) if walls else None,
        "isolation": sorted({str(r["isolation"]) for r in result.rows}),
        "workers": None if args.cluster else args.workers, "cluster": args.cluster, "out": str(out),
    }
    report = _report(figures, summary, len(CLASSES))
    files.write_json(out / "sweep.json", {"figures": figures, "summary": summary})
    files.write_bytes(out / "table.md", (report + "\n").encode())
    if args.docs:
        publish(out, Path(args.docs))
    if args.json:
        print(json.dumps({"figures": figures, "summary": summary}, indent=2))
    else:
        print(report)
        print()
        print(f"files: {out} (sweep.json, table.md), {out / 'batch'} (summary.csv, summary.json, "
              "gains-unaware.png, staleness-aware-unaware.png)", file=sys.stderr)  # a local path: not the table's
    return 1 if result.failed else 0


DOCS_FILES = {"table.md": "sweep-table.md", "batch/summary.csv": "sweep-summary.csv",
              "batch/summary.json": "sweep-summary.json", "batch/gains-unaware.png": "sweep-gains-unaware.png",
              "batch/staleness-aware-unaware.png": "sweep-staleness.png"}


def publish(out: Path, docs: Path) -> None:
    """The sweep's table, summaries and figures copied to ``docs`` (each written atomically)."""
    for src, dst in DOCS_FILES.items():
        if (out / src).is_file():
            files.write_bytes(docs / dst, (out / src).read_bytes())


def resummarize(out: Path, as_json: bool) -> int:
    """summary.json/csv, the gain figures, sweep.json and table.md again from DIR/batch/results.json."""
    from testbed.report import gainplots, statistics

    try:
        rows = batch.read_results(out / "batch" / "results.json")
        old = files.read_json(out / "sweep.json", "sweep") if (out / "sweep.json").is_file() else {}
    except TestbedError as err:
        print(f"sweep: {err}", file=sys.stderr)
        return 2
    summary = statistics.write(rows, out / "batch")
    gainplots.write(rows, out / "batch")
    figures = {"scenarios": len({r["scenario"] for r in rows}), "runs": len(rows),
               "failed_runs": sum(1 for r in rows if r["failed"]), "seconds": None,
               "isolation": sorted({str(r["isolation"]) for r in rows}), "workers": None, "cluster": None,
               "out": str(out), **(old.get("figures") or {})}
    report = _report(figures, summary, len({r["group"] for r in rows}))
    files.write_json(out / "sweep.json", {"figures": figures, "summary": summary})
    files.write_bytes(out / "table.md", (report + "\n").encode())
    print(json.dumps({"figures": figures, "summary": summary}, indent=2) if as_json else report)
    return 1 if figures["failed_runs"] else 0


def _report(figures: dict[str, Any], summary: dict[str, Any], classes: int) -> str:
    """The sweep in markdown: how it ran, the table, every failed run with its reason."""
    where = f"cluster {figures['cluster']}" if figures["cluster"] else f"--workers {figures['workers']}"
    took = "time not recorded" if figures["seconds"] is None else f"{figures['seconds'] / 60:.1f} min ({where})"
    lines = [CLAIM, "",
             f"{figures['scenarios']} scenarios in {classes} size classes, {figures['runs']} runs, "
             f"{took}, isolation {', '.join(figures['isolation'])}", "",
             markdown(summary)]
    if summary["failed_runs"]:
        lines += ["", f"failed runs ({len(summary['failed_runs'])}):"]
        lines += [f"- {Path(f['run_dir']).name}: {f['reason']}" for f in summary["failed_runs"]]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
