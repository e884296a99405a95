"""Reading the event logs of a run directory: check, merge by time, filter, follow.

A run directory holds one JSON-lines log per node, ``nodes/<node>.jsonl`` (see
:mod:`testbed.emu.eventlog`). This module reads them for ``testbed logs``; it never writes.

- :func:`open_run` checks the directory and returns a :class:`RunLogs` (one
  :class:`LogReader` per selected node);
- :meth:`RunLogs.read_all` merges everything written so far in ``(t, step, node)`` order;
- :meth:`RunLogs.follow` then yields what is appended, batch by batch, until told to stop.

Every problem is an :class:`~testbed.errors.InputError` whose message names the file and,
for a bad line, its line number. A final line without its newline is what a crash leaves
(each event is one ``write``): it is skipped with a warning, or, when following, kept until
the rest of it arrives.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from testbed.constants import STEPPER
from testbed.emu.eventlog import EVENTS
from testbed.errors import InputError

logger = logging.getLogger(__name__)

Record = dict[str, Any]
REQUIRED = ("t", "step", "node", "event")
POLL_SECONDS = 0.2


def check_events(names: Iterable[str]) -> frozenset[str]:
    """The event names to keep; an unknown name is an error that lists the valid ones."""
    chosen = frozenset(names)
    unknown = sorted(chosen - EVENTS.keys())
    if unknown:
        raise InputError(f"--event {unknown[0]}: unknown event name (valid: {', '.join(sorted(EVENTS))})")
    return chosen


def order_key(record: Record) -> tuple[float, int, str]:
    """The merge order of events from different nodes: time, then step, then node."""
    return (record["t"], record["step"], record["node"])


@dataclass
class LogReader:
    """Reads one node's log incrementally: complete lines are parsed, a partial last line waits."""

    path: Path
    node: str
    offset: int = 0  # bytes consumed (complete lines only)
    line_number: int = 0  # lines consumed
    pending: bytes = b""  # a last line without its newline, as read so far
    seq: int = 0  # records returned: keeps a node's own order among equal keys

    def poll(self) -> list[tuple[tuple[float, int, str], int, Record]]:
        """Parse the complete lines appended since the last call; [] if there are none."""
        try:
            with self.path.open("rb") as fh:
                fh.seek(0, 2)
                size = fh.tell()
                if size < self.offset + len(self.pending):
                    raise InputError(f"{self.path}: the log shrank while being read (truncated or replaced)")
                fh.seek(self.offset + len(self.pending))
                chunk = self.pending + fh.read()
        except FileNotFoundError:
            raise InputError(f"{self.path}: the log disappeared while being read") from None
        except OSError as err:
            raise InputError(f"{self.path}: cannot read it ({err.strerror})") from None
        *lines, self.pending = chunk.split(b"\n")
        out = []
        for raw in lines:
            self.line_number += 1
            self.offset += len(raw) + 1
            if not raw.strip():
                continue
            record = self._parse(raw, self.line_number)
            out.append((order_key(record), self.seq, record))
            self.seq += 1
        return out

    def finish(self) -> tuple[list[tuple[tuple[float, int, str], int, Record]], str | None]:
        """At the end of reading: the pending last line as a record if it is one, or a warning."""
        if not self.pending.strip():
            return [], None
        raw, number = self.pending, self.line_number + 1
        try:
            record = self._parse(raw, number)
        except InputError:
            return [], f"{self.path}:{number}: skipping a truncated last line ({len(raw)} bytes; did the node crash?)"
        self.pending, self.offset, self.line_number = b"", self.offset + len(raw), number
        self.seq += 1
        return [(order_key(record), self.seq - 1, record)], None

    def _parse(self, raw: bytes, number: int) -> Record:
        where = f"{self.path}:{number}"
        try:
            record = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{where}: not a JSON object: {_excerpt(raw)}") from None
        if not isinstance(record, dict):
            raise InputError(f"{where}: not a testbed event (a JSON {type(record).__name__}, not an object)")
        missing = [k for k in REQUIRED if k not in record]
        if missing:
            raise InputError(f"{where}: not a testbed event (missing {', '.join(missing)})")
        t, step, node, event = (record[k] for k in REQUIRED)
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
            raise InputError(f"{where}: not a testbed event (t is {t!r}, not a number of seconds)")
        if isinstance(step, bool) or not isinstance(step, int):
            raise InputError(f"{where}: not a testbed event (step is {step!r}, not an integer)")
        if node != self.node and self.node == STEPPER and event == "fault":
            # Runs recorded before the clock named the radio in its own field wrote it as node.
            record = {"t": t, "step": step, "node": STEPPER, "event": event, "radio": node,
                      **{k: v for k, v in record.items() if k not in REQUIRED}}
        elif node != self.node:
            raise InputError(f"{where}: not a testbed event of {self.node} (node is {node!r})")
        if event not in EVENTS:
            raise InputError(f"{where}: not a testbed event (unknown event name {event!r})")
        return record


def _excerpt(raw: bytes, limit: int = 40) -> str:
    text = raw.decode("utf-8", "replace")
    return repr(text if len(text) <= limit else text[: limit - 3] + "...")


@dataclass
class RunLogs:
    """The logs of the selected nodes of one run directory."""

    run_dir: Path
    readers: dict[str, LogReader]
    discover: bool = False  # pick up logs of nodes that appear later (all nodes were asked for)
    warn: Callable[[str], None] = field(default=logger.warning)

    def read_all(self) -> list[Record]:
        """Everything written so far, merged; a truncated last line is skipped with a warning."""
        batch = [item for reader in self.readers.values() for item in reader.poll()]
        for reader in self.readers.values():
            items, warning = reader.finish()
            batch += items
            if warning:
                self.warn(warning)
        return _merge(batch)

    def read_available(self) -> list[Record]:
        """Everything written so far in complete lines, merged; partial last lines wait."""
        return _merge([item for reader in self._current().values() for item in reader.poll()])

    def follow(self, stop: threading.Event | None = None, poll_seconds: float = POLL_SECONDS) -> Iterator[list[Record]]:
        """Yield the events appended since the last read, one merged batch per poll, until ``stop``."""
        stop = stop or threading.Event()
        while not stop.wait(poll_seconds):
            batch = self.read_available()
            if batch:
                yield batch

    def _current(self) -> dict[str, LogReader]:
        if self.discover:
            for node, path in _node_logs(self.run_dir).items():
                self.readers.setdefault(node, LogReader(path, node))
        return self.readers


def _merge(batch: list[tuple[tuple[float, int, str], int, Record]]) -> list[Record]:
    batch.sort(key=lambda item: (item[0], item[1]))
    return [record for _, _, record in batch]


def _node_logs(run_dir: Path) -> dict[str, Path]:
    nodes = run_dir / "nodes"
    try:
        return {p.stem: p for p in sorted(nodes.iterdir()) if p.suffix == ".jsonl" and p.is_file()}
    except OSError as err:
        raise InputError(f"{nodes}: cannot list it ({err.strerror})") from None


def open_run(run_dir: str | Path, nodes: Iterable[str] = (), *, follow: bool = False,
             warn: Callable[[str], None] = logger.warning) -> RunLogs:
    """Check ``run_dir`` and select the logs of ``nodes`` (default: every node)."""
    run_dir = Path(run_dir)
    if not run_dir.exists():
        raise InputError(f"{run_dir}: no such run directory")
    if not run_dir.is_dir():
        raise InputError(f"{run_dir}: not a run directory (not a directory)")
    if not (run_dir / "nodes").is_dir():
        raise InputError(f"{run_dir}: not a run directory (no nodes/ folder)")
    available = _node_logs(run_dir)
    wanted = list(dict.fromkeys(nodes))
    for node in wanted:
        if node not in available:
            known = ", ".join(available) or "none"
            raise InputError(f"{run_dir}: no log for node {node!r} (nodes with logs: {known})")
    if not available and not follow:
        raise InputError(f"{run_dir}: empty run (no node logs in nodes/)")
    selected = wanted or list(available)
    readers = {node: LogReader(available[node], node) for node in selected}
    return RunLogs(run_dir, readers, discover=follow and not wanted, warn=warn)


# -- formatting for people ------------------------------------------------------------------
def format_event(record: Record, node_width: int = 8) -> str:
    """One line: time, step, node, event, then the other fields as key=value."""
    rest = " ".join(f"{k}={_compact(v)}" for k, v in record.items() if k not in REQUIRED)
    line = f"{record['t']:10.3f}  s{record['step']:<4} {record['node']:<{node_width}} {record['event']:<16}"
    return (line + " " + rest).rstrip() if rest else line.rstrip()


def _compact(value: Any) -> str:
    if isinstance(value, str) and value and all(c.isalnum() or c in "_-.:/" for c in value):
        return value
    return json.dumps(value, separators=(",", ":"), ensure_ascii=False, default=str)


def format_json(record: Record) -> str:
    return json.dumps(record, separators=(",", ":"), ensure_ascii=False)

