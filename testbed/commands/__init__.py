"""One module per ``testbed`` sub-command; each exposes ``add_arguments(parser)`` and ``run(args) -> int``."""

from __future__ import annotations

import argparse
from typing import Callable


def whole_number(minimum: int, noun: str = "a whole number") -> Callable[[str], int]:
    """An argparse ``type``: an integer >= ``minimum``, else a one-line usage error."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {noun} >= {minimum}")
        return value

    return parse
