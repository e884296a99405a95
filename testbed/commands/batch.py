"""``testbed batch TOPOLOGY...``: headless experiments, a progress bar, results and plots.

Writes DIR/<scenario>-<strategy>-r<k>/ (one run directory per run), DIR/results.csv,
DIR/results.json, DIR/summary.csv and DIR/summary.json (statistics per group and strategy,
paired gains of aware), DIR/performance.png (and one PNG per metric), DIR/gains-*.png and
DIR/staleness-aware-*.png. With --cluster ADDRESS every mission runs on a Dask worker and
its run directory comes back here (DIR/cluster.json says where each ran). Exit 0 when every run
completed its mission, 1 when any failed, 2 for bad input (nothing is run then).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from testbed import constants
from testbed.commands import whole_number
from testbed.report import summary
from testbed.run import batch


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("topologies", nargs="+", metavar="TOPOLOGY", help="scenario YAML files")
    p.add_argument("--strategies", default="aware,unaware",
                   help=f"comma-separated strategies among {', '.join(batch.STRATEGIES)} (default aware,unaware)")
    p.add_argument("--repeat", type=whole_number(1), default=1, metavar="N",
                   help="runs per scenario and strategy, all with the scenario's seed (default 1)")
    p.add_argument("--workers", type=whole_number(1), default=1, metavar="N", help="missions run in parallel processes (default 1)")
    p.add_argument("--out", required=True, metavar="DIR", help="batch directory: must not exist or be empty")
    p.add_argument("--replanning", default=constants.DEFAULT_REPLANNING, metavar="MODES",
                   help=f"comma-separated replanning modes among {', '.join(constants.REPLANNING)}, run side by side "
                        f"(default {constants.DEFAULT_REPLANNING})")
    p.add_argument("--isolation", default="auto", choices=batch.ISOLATIONS,
                   help="netns, process or auto, as for `testbed up` (default auto)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run every mission on the workers of this Dask scheduler (tcp://host:8786; "
                        "pip install '.[cluster]'); --workers is then ignored")


def run(args: argparse.Namespace) -> int:
    console = Console() if sys.stdout.isatty() else Console(width=160)  # a log file gets the whole table
    err = Console(stderr=True)
    # Everything is validated before a single run starts (and before DIR is created).
    specs = batch.plan_runs(args.topologies, args.strategies, args.repeat, args.out, args.isolation, args.replanning)
    batch.check_out(args.out)
    progress = Progress(
        TextColumn("[bold]batch"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[state]}"),
        TextColumn("{task.fields[last]}"),
        TimeElapsedColumn(), console=err, transient=False,
    )
    task = progress.add_task("runs", total=len(specs), last="", state="")
    failed = [0]

    def on_result(row: dict[str, Any], done: int, total: int) -> None:
        failed[0] += bool(row["failed"])
        state = "FAILED" if row["failed"] else f"length {row['mission_length']}, staleness {row['total_staleness']}"
        progress.update(task, completed=done, last=f"{row['scenario']}/{row['strategy']}/r{row['repeat']}: {state}")
        if args.cluster is None:
            progress.update(task, state=f"failed {failed[0]}")

    def on_state(done: int, running: int, failed: int) -> None:  # the cluster's view: who is running now
        progress.update(task, completed=done, state=f"running {running}, failed {failed}")

    with progress:
        result = batch.run_batch(args.topologies, args.strategies, args.repeat, args.workers, args.out,
                                 args.isolation, on_result=on_result, cluster=args.cluster, on_state=on_state,
                                 replanning=args.replanning)
    console.print(summary_table(result.rows))
    console.print(f"results: {result.out / 'results.csv'}, {result.out / 'results.json'}, {result.out / 'performance.png'}, "
                  f"{result.out / 'summary.csv'}, {result.out / 'summary.json'}")
    if result.failed:
        first = next(r for r in result.rows if r["failed"])
        err.print(f"{result.failed} of {len(result.rows)} runs failed; first: {first['run_dir']}: {first['error'] or 'mission incomplete'}")
        return 1
    return 0


def summary_table(rows: list[dict[str, Any]]) -> Table:
    table = Table(title="batch: mean \\[min-max] over the completed runs of each scenario and strategy",
                  caption="plan: the planner's prediction; agree: every repeat gave the same figures")
    for col in ("scenario", "strategy", "runs", "failed", "length", "plan", "staleness", "plan", "agree", "wall s"):
        names = col in ("scenario", "strategy")
        table.add_column(col, justify="left" if names else "right", no_wrap=names)
    for s in summary.summarize(rows):
        table.add_row(
            s["scenario"], s["strategy"], str(s["runs"]), str(s["failed"]) if s["failed"] else "-",
            _stat(s["mission_length"]), _s(s["planned_mission_length"]),
            _stat(s["total_staleness"]), _s(s["planned_total_staleness"]),
            "yes" if s["identical"] else "[red]no[/]", _stat(s["wall_seconds"], 1),
        )
    return table


def _stat(stat: summary.Stat | None, digits: int = 1) -> str:
    if stat is None:
        return "[red]failed[/]"
    mean = f"{stat.mean:.{digits}f}".rstrip("0").rstrip(".") if digits else str(stat.mean)
    if stat.min == stat.max:
        return mean
    return f"{mean} \\[{_n(stat.min)}-{_n(stat.max)}]"


def _n(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:.1f}"


def _s(v: object) -> str:
    return "-" if v is None else str(v)

