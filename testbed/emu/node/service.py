"""What a node service is: a base whose hooks the node calls; every hook is optional."""

from __future__ import annotations

from typing import Any


class Service:
    """A node service; every hook is optional (the defaults do nothing)."""

    def start(self) -> None:
        """Schedule the service's timers (the node's timeline starts at emulated time 0)."""

    def on_step(self, step: int) -> None:
        """The harness applied ``step`` (position, radio state) at the step's start."""

    def on_plan(self, plan: dict[str, Any]) -> None:
        """A mission plan arrived (briefed before launch, or over the air)."""

    def report(self) -> dict[str, Any]:
        return {}
