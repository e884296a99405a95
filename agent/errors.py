"""The exceptions of the reasoning side.

    AgentError          base: ``str(err)`` is a one-line message for people
     └── NoPlanError    no plan reaches the goal within the horizon (or the time budget)
"""

from __future__ import annotations


class AgentError(Exception):
    """Base class of every error raised by the agent package."""


class NoPlanError(AgentError):
    """The planner found no plan; the message says why in one line."""

