"""``testbed render RUN_DIR [--step N] [--out FILE.png] [--gif]``: draw the scenario of a run.

With ``--step N``: one PNG of that step (default RUN_DIR/render-stepN.png). Without: every
step as a strip of small panels (default RUN_DIR/render-strip.png) and, with ``--gif``, an
animation beside it (RUN_DIR/render.gif, or FILE.gif next to --out FILE.png).
"""

from __future__ import annotations

import argparse

from testbed.commands import whole_number
from testbed.report import render


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory written by `testbed up` or `testbed batch`")
    p.add_argument("--step", type=whole_number(0, "a step number"), metavar="N", help="draw only this step (default: every step as a strip)")
    p.add_argument("--out", metavar="FILE.png", help="output PNG (default inside RUN_DIR)")
    p.add_argument("--gif", action="store_true", help="also write an animated GIF of every step")


def run(args: argparse.Namespace) -> int:
    done = render.render(args.run_dir, step=args.step, out=args.out, gif=args.gif)
    print(done["png"])
    if done["gif"] is not None:
        print(done["gif"])
    return 0
