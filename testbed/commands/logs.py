"""``testbed logs RUN_DIR [NODE...] [--event NAME] [--follow] [--json]``: a run's event logs.

Merges the per-node logs of a run directory by (t, step, node) and prints one line per event,
for people, or the events themselves as JSON lines (``--json``). ``--follow`` goes on printing
what the nodes append until Ctrl-C. The reading is :mod:`testbed.report.logreader`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys

from testbed.emu.eventlog import EVENTS
from testbed.errors import InputError
from testbed.report import logreader


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (holds nodes/<node>.jsonl)")
    p.add_argument("nodes", nargs="*", metavar="NODE", help="only these nodes (default: all)")
    p.add_argument(
        "--event", action="append", default=[], metavar="NAME",
        help=f"only events of this name (repeatable); one of: {', '.join(sorted(EVENTS))}",
    )
    p.add_argument("--follow", "-f", action="store_true", help="keep printing events as they are appended (Ctrl-C ends)")
    p.add_argument("--json", action="store_true", help="print the events as JSON lines")


def _warn(message: str) -> None:
    print(f"testbed logs: warning: {message}", file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    events = logreader.check_events(args.event)
    logs = logreader.open_run(args.run_dir, args.nodes, follow=args.follow, warn=_warn)
    width = max([8, *(len(n) for n in logs.readers)])

    def show(records: list[logreader.Record]) -> None:
        lines = [
            logreader.format_json(r) if args.json else logreader.format_event(r, width)
            for r in records
            if not events or r["event"] in events
        ]
        if lines:
            sys.stdout.write("\n".join(lines) + "\n")
            sys.stdout.flush()

    try:
        if not args.follow:
            records = logs.read_all()
            if not records:
                raise InputError(f"{args.run_dir}: empty run (no events in its node logs)")
            show(records)
            return 0
        # Ctrl-C ends it, also when started with SIGINT ignored (a shell's background job),
        # as it ends `testbed up` and `testbed batch`.
        previous = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            show(logs.read_available())
            for batch in logs.follow():
                show(batch)
        finally:
            signal.signal(signal.SIGINT, previous)
    except KeyboardInterrupt:  # the normal end of --follow
        pass
    except BrokenPipeError:  # piped into `head` and the reader left: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
    return 0
