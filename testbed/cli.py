"""The ``testbed`` command: argument parsing, and the only place errors become exit codes.

Exit status: 0 success, 1 the mission failed (or a run could not go on), 2 bad input or usage.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from agent.errors import AgentError
from testbed.errors import InputError, TestbedError, TopologyError

COMMANDS: dict[str, str] = {
    "up": "run one mission to the end in the emulator",
    "plan": "run only the mission planner and print the plan",
    "batch": "run headless experiments and write results.csv, results.json and plots",
    "logs": "print the per-node event logs of a run, merged by time",
    "validate": "check topology files and print a one-line summary of each",
    "generate": "write random scenario files, reproducible from a seed",
    "clean": "remove what crashed runs of this program left behind",
    "render": "draw the scenario of a run at a step as a PNG",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, as for any bad input
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (the others pull in clingo,
    matplotlib or pyroute2, which would make every call slow to start)."""
    parser = _Parser(prog="testbed", description=__doc__.splitlines()[0])
    parser.add_argument("--verbose", "-v", action="store_true", help="debug logging to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == command:
            module = importlib.import_module(f"testbed.commands.{name}")
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def _command_of(argv: list[str]) -> str | None:
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
    try:
        return int(args._run(args))
    except (TopologyError, InputError) as err:
        print(f"testbed {args.command}: {err}", file=sys.stderr)
        return 2
    except (TestbedError, AgentError) as err:
        print(f"testbed {args.command}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"testbed {args.command}: interrupted", file=sys.stderr)
        return 130
