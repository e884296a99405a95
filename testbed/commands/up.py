"""``testbed up``: not built yet."""

from __future__ import annotations

import argparse

from testbed.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("rest", nargs="*")


def run(args: argparse.Namespace) -> int:
    raise InputError("testbed up is not built yet")
