"""``testbed clean [--dry-run]``: remove exactly what crashed runs of this program recorded.

A run records every namespace, veth pair and process before creating it (see
:mod:`testbed.run.registry`). This command finds the records whose harness process is dead,
kills the recorded processes whose pid and start time still match, deletes the recorded
veths and namespaces that still exist, and prints what it removed. Nothing is chosen by a
name pattern. Exit status 0 (also when there is nothing to clean), 1 if something recorded
could not be removed (the record is kept, so a later ``testbed clean`` tries again).
"""

from __future__ import annotations

import argparse

from testbed.errors import RunError
from testbed.run import registry


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dry-run", action="store_true", help="list what would be removed, remove nothing")


def run(args: argparse.Namespace) -> int:
    dead = registry.leftovers()
    if not dead:
        print("nothing to clean: no crashed runs recorded in", registry.state_dir())
        return 0
    failed = 0
    for record in dead:
        try:
            report = registry.clean(record, dry_run=args.dry_run)
        except RunError as err:  # its harness came back to life between the two looks
            print(f"run {record.run_id}: skipped ({err})")
            continue
        for line in report.lines():
            print(line)
        failed += bool(report.errors)
    verb = "would clean" if args.dry_run else "cleaned"
    print(f"{verb} {len(dead) - failed} of {len(dead)} crashed run(s)")
    return 1 if failed else 0
