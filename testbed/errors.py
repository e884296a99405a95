"""The exceptions of the emulator; only the CLI turns them into messages and exit codes.

    TestbedError                  base: anything the user can fix or must be told of
     ├── TopologyError            a scenario file is malformed (file, key path, value, expected)
     ├── InputError               any other bad input: a plan file, a run directory, an option
     ├── KernelError              a namespace / veth / address operation failed
     └── RunError                 a run could not go on (broker died, node failed to start, ...)
          └── ReportedError       a child said what went wrong, on its control channel
"""

from __future__ import annotations


class TestbedError(Exception):
    """Base class: ``str(err)`` is a one-line message for people."""

    __test__ = False  # not a pytest test class, despite the name


class TopologyError(TestbedError):
    def __init__(self, file: str, key: str, value: object, expected: str) -> None:
        self.file, self.key, self.value, self.expected = file, key, value, expected
        shown = _short(value)
        where = f"{file}: {key}" if key else file
        super().__init__(f"{where}: got {shown}, expected {expected}")


class InputError(TestbedError):
    pass


class KernelError(TestbedError):
    """A kernel operation failed; carries the operation and the kernel's reason."""

    def __init__(self, operation: str, reason: str) -> None:
        self.operation, self.reason = operation, reason
        super().__init__(f"{operation}: {reason}")


class RunError(TestbedError):
    pass


class ReportedError(RunError):
    """A child process answered with an error (a message it could not carry out, or a bug it
    hit): it is broken, not a radio that failed, even if it has stopped since."""


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
