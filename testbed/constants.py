"""The words and patterns every layer shares, defined once.

Names (of nodes, targets, scenarios) become file names and ASP constants; the emulator's own
processes log under names that no radio can have (they start with ``@``), so a radio may be
called ``broker`` or ``clock`` without colliding with anything.
"""

from __future__ import annotations

import re

STRATEGIES = ("aware", "unaware", "optimistic")
ISOLATIONS = ("auto", "netns", "process")
MODES = ("lockstep", "realtime")
# How the UAVs' agents replan: alone and silent; telling each UAV in contact their plans;
# and, in contact, one plan for the whole component (agent.simulator, the node's services).
REPLANNING = ("isolated", "share", "joint")
DEFAULT_REPLANNING = "joint"

NAME_PATTERN = r"^[a-z][a-z0-9_-]{0,31}$"  # as shown to users
NAME_RE = re.compile(r"^[a-z][a-z0-9_-]{0,31}\Z")  # as checked: ``$`` would accept a trailing newline
RUN_ID_RE = re.compile(r"^[0-9a-f]{6}\Z")  # a run's id: 3 random bytes in hex

# The emulator's processes in a run directory's nodes/: logs and stderr files.
BROKER = "@broker"
STEPPER = "@clock"
ZYGOTE = "@zygote"
REASONING_ZYGOTE = "@zygote-reasoning"
