"""The exceptions of the reasoning side.

    AgentError          base: ``str(err)`` is a one-line message for people
     ├── NoPlanError    no plan reaches the goal within the horizon (or the time budget)
     └── OutOfBudget    a reasoning call's budget ran out before any answer (``bound`` says which)
"""

from __future__ import annotations


class AgentError(Exception):
    """Base class of every error raised by the agent package."""


class NoPlanError(AgentError):
    """The planner found no plan; the message says why in one line."""



class OutOfBudget(AgentError):
    """A reasoning call's budget ran out before it found any answer: not a contradiction.

    ``bound``: ``"conflicts"`` (the deterministic budget) or ``"wall"`` (the safety net).
    """

    def __init__(self, message: str, bound: str | None) -> None:
        super().__init__(message)
        self.bound = bound
