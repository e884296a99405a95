"""Realtime: an agent that missed a step's deadline answers that step later. Its move is
stale (the UAV hovered instead) and must never be applied to the step being asked."""

from __future__ import annotations

import pytest

from testbed.emu import protocol
from testbed.errors import RunError
from testbed.run.stepper import _action


class FakeControl:
    def __init__(self, replies: list[object]) -> None:
        self.replies = list(replies)

    def recv(self, timeout: float | None = None) -> object:
        if not self.replies:
            raise TimeoutError("nothing more")
        return self.replies.pop(0)


class FakeChild:
    name = "u1"

    def __init__(self, replies: list[object]) -> None:
        self.control = FakeControl(replies)

    def stderr_tail(self) -> str:
        return ""


def test_a_late_answer_for_an_earlier_step_is_dropped():
    child = FakeChild([protocol.Action(3, (2, 0)), protocol.Action(4, (4, 0))])
    assert _action(child, 4, 1.0).move == (4, 0)


def test_only_a_late_answer_means_the_uav_hovers():
    with pytest.raises(TimeoutError):
        _action(FakeChild([protocol.Action(3, (2, 0))]), 4, 1.0)


def test_an_answer_for_a_future_step_is_an_error():
    with pytest.raises(RunError, match="answered step 5 when asked for step 4"):
        _action(FakeChild([protocol.Action(5, (2, 0))]), 4, 1.0)
