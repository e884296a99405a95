"""The registry of what a run created, so that nothing outlives it, even a SIGKILLed harness.

Per run, ``<run_dir>/resources.json`` lists every namespace, veth pair and process the run
created (each entry marked ``removed`` once the run removed it), with each process's
``create_time`` (psutil) so that a recycled pid is never mistaken for ours. A copy of the
same record sits in an index of live runs, one file per run under the state directory:

    $TESTBED_STATE_DIR, else /run/uav-testbed (root), else $XDG_RUNTIME_DIR/uav-testbed,
    else /tmp/uav-testbed-<uid>

so ``testbed clean`` finds the runs whose harness died without reading any run directory.
Both files are rewritten atomically (temp file + ``os.replace``) on every change, and every
resource is recorded *before* it is created. :meth:`Registry.close` removes the index entry
after a clean teardown.

:func:`leftovers` returns the records whose harness process is gone; :func:`clean` removes
exactly what such a record lists and is still there: it kills the recorded processes whose
pid *and* create time still match (SIGTERM, then SIGKILL), then any process still inside a
recorded namespace (none but the run's own can be there, and a namespace cannot be freed
while it has one), deletes the recorded veths and namespaces that still exist, and drops the
index entry. Nothing is ever chosen by a name pattern.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import psutil

from testbed import constants
from testbed.errors import KernelError, RunError

logger = logging.getLogger(__name__)

STATE_ENV = "TESTBED_STATE_DIR"
FILE_NAME = "resources.json"
FORMAT_VERSION = 1
TERM_TIMEOUT_S = 2.0
# psutil derives create_time from the boot time, which can shift by a second when the clock is
# stepped; a pid is recycled only after the pid space wraps, never within a second of the start.
CREATE_TIME_TOLERANCE_S = 1.0


def state_dir() -> Path:
    """Where the index of live runs lives (see the module docstring)."""
    env = os.environ.get(STATE_ENV)
    if env:
        return Path(env)
    if os.geteuid() == 0:
        return Path("/run/uav-testbed")
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime:
        return Path(runtime) / "uav-testbed"
    return Path(f"/tmp/uav-testbed-{os.getuid()}")


def process_create_time(pid: int) -> float | None:
    """psutil's create time of a running process, None if there is none (or it is a zombie)."""
    try:
        proc = psutil.Process(pid)
        if proc.status() == psutil.STATUS_ZOMBIE:
            return None
        return proc.create_time()
    except (psutil.NoSuchProcess, psutil.AccessDenied, ValueError):
        return None


def _same_process(pid: int, create_time: float | None) -> bool:
    now = process_create_time(pid)
    return now is not None and create_time is not None and abs(now - create_time) <= CREATE_TIME_TOLERANCE_S


# -- records -----------------------------------------------------------------------------
@dataclass(frozen=True)
class PidEntry:
    pid: int
    create_time: float | None
    label: str = ""
    removed: bool = False


@dataclass(frozen=True)
class VethEntry:
    name: str
    namespace: str | None  # None: the root namespace
    removed: bool = False


@dataclass(frozen=True)
class NamespaceEntry:
    name: str
    removed: bool = False


@dataclass
class RunRecord:
    """What one run recorded; ``index_path`` is its entry in the index of live runs."""

    run_id: str
    run_dir: str
    harness_pid: int
    harness_create_time: float | None
    created_at: float
    namespaces: list[NamespaceEntry] = field(default_factory=list)
    veths: list[VethEntry] = field(default_factory=list)
    pids: list[PidEntry] = field(default_factory=list)
    closed: bool = False
    index_path: Path | None = None

    def harness_alive(self) -> bool:
        if self.harness_create_time is None:  # could not be read: be careful, trust the pid alone
            return process_create_time(self.harness_pid) is not None
        return _same_process(self.harness_pid, self.harness_create_time)

    def live(self) -> tuple[list[NamespaceEntry], list[VethEntry], list[PidEntry]]:
        """The entries the run did not remove itself."""
        return ([n for n in self.namespaces if not n.removed], [v for v in self.veths if not v.removed],
                [p for p in self.pids if not p.removed])

    def to_json(self) -> dict[str, Any]:
        return {
            "version": FORMAT_VERSION,
            "run_id": self.run_id,
            "run_dir": self.run_dir,
            "harness": {"pid": self.harness_pid, "create_time": self.harness_create_time},
            "created_at": self.created_at,
            "closed": self.closed,
            "namespaces": [{"name": n.name, "removed": n.removed} for n in self.namespaces],
            "veths": [{"name": v.name, "namespace": v.namespace, "removed": v.removed} for v in self.veths],
            "pids": [{"pid": p.pid, "create_time": p.create_time, "label": p.label, "removed": p.removed}
                     for p in self.pids],
        }

    @classmethod
    def from_json(cls, data: Any, index_path: Path | None = None) -> "RunRecord":
        """Parse a record; ValueError naming what is wrong."""
        try:
            if not isinstance(data, dict) or data.get("version") != FORMAT_VERSION:
                raise ValueError("not a resources record of this version")
            run_id = data["run_id"]
            if not isinstance(run_id, str) or not constants.RUN_ID_RE.match(run_id):
                raise ValueError(f"bad run id {run_id!r}")
            harness = data["harness"]
            record = cls(
                run_id=run_id,
                run_dir=str(data["run_dir"]),
                harness_pid=_int(harness["pid"]),
                harness_create_time=_opt_float(harness["create_time"]),
                created_at=float(data["created_at"]),
                namespaces=[NamespaceEntry(_str(n["name"]), bool(n["removed"])) for n in data["namespaces"]],
                veths=[VethEntry(_str(v["name"]), None if v["namespace"] is None else _str(v["namespace"]),
                                 bool(v["removed"])) for v in data["veths"]],
                pids=[PidEntry(_int(p["pid"]), _opt_float(p["create_time"]), str(p.get("label", "")),
                               bool(p["removed"])) for p in data["pids"]],
                closed=bool(data.get("closed", False)),
                index_path=index_path,
            )
        except (KeyError, TypeError, AttributeError) as err:
            raise ValueError(f"malformed resources record ({type(err).__name__}: {err})") from None
        return record


def _int(value: Any) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ValueError(f"bad pid {value!r}")
    return value


def _opt_float(value: Any) -> float | None:
    if value is None:
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"bad time {value!r}")
    return float(value)


def _str(value: Any) -> str:
    if not isinstance(value, str) or not value or "/" in value or value in (".", ".."):
        raise ValueError(f"bad name {value!r}")
    return value


def _write_json(path: Path, data: dict[str, Any]) -> None:
    """Write atomically: a temp file in the same directory, then ``os.replace``."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, separators=(",", ":"))
            fh.write("\n")
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


# -- the registry ------------------------------------------------------------------------
class Registry:
    """The record of one run, kept on disk as it changes (thread-safe)."""

    def __init__(self, run_dir: str | os.PathLike[str], run_id: str, *, state: str | os.PathLike[str] | None = None) -> None:
        if not constants.RUN_ID_RE.match(run_id):
            raise RunError(f"run id {run_id!r} is not 6 lowercase hex characters")
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / FILE_NAME
        self.index_dir = Path(state) if state is not None else state_dir()
        self.index_path = self.index_dir / f"{run_id}.json"
        self._lock = threading.Lock()
        pid = os.getpid()
        self.record = RunRecord(run_id, str(self.run_dir.resolve()), pid, process_create_time(pid), time.time(),
                                index_path=self.index_path)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.index_dir.mkdir(parents=True, exist_ok=True, mode=0o700)
        try:  # claim the run id: O_EXCL, so two runs never share an index entry
            os.close(os.open(self.index_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except FileExistsError:
            raise RunError(f"run id {run_id} is already recorded in {self.index_path}") from None
        self._save()

    @property
    def run_id(self) -> str:
        return self.record.run_id

    def _save(self) -> None:
        data = self.record.to_json()
        _write_json(self.path, data)
        if not self.record.closed:
            _write_json(self.index_path, data)

    def add_planned(self, namespaces: Sequence[str] = (), veths: Sequence[tuple[str, str | None]] = ()) -> None:
        """Record, in one write, namespaces and (veth, namespace) pairs about to be created."""
        with self._lock:
            changed = False
            for name in namespaces:
                _str(name)
                if not any(n.name == name and not n.removed for n in self.record.namespaces):
                    self.record.namespaces.append(NamespaceEntry(name))
                    changed = True
            for name, namespace in veths:
                _str(name)
                if not any(v.name == name and v.namespace == namespace and not v.removed for v in self.record.veths):
                    self.record.veths.append(VethEntry(name, namespace))
                    changed = True
            if changed:
                self._save()

    def remove_many(self, namespaces: Sequence[str] = (), veths: Sequence[str] = (), pids: Sequence[int] = ()) -> None:
        """Mark, in one write, resources the run removed itself."""
        ns_set, veth_set, pid_set = set(namespaces), set(veths), set(pids)
        with self._lock:
            self.record.namespaces = [NamespaceEntry(n.name, True) if n.name in ns_set else n
                                      for n in self.record.namespaces]
            self.record.veths = [VethEntry(v.name, v.namespace, True) if v.name in veth_set else v
                                 for v in self.record.veths]
            self.record.pids = [PidEntry(p.pid, p.create_time, p.label, True) if p.pid in pid_set else p
                                for p in self.record.pids]
            self._save()

    def add_namespace(self, name: str) -> None:
        """Record a namespace about to be created."""
        _str(name)
        with self._lock:
            if any(n.name == name and not n.removed for n in self.record.namespaces):
                return
            self.record.namespaces.append(NamespaceEntry(name))
            self._save()

    def remove_namespace(self, name: str) -> None:
        """The run deleted this namespace itself."""
        with self._lock:
            self.record.namespaces = [NamespaceEntry(n.name, True) if n.name == name else n
                                      for n in self.record.namespaces]
            self._save()

    def add_veth(self, name: str, namespace: str | None = None) -> None:
        """Record a veth (by the name of the end that is deleted) about to be created in ``namespace``."""
        _str(name)
        with self._lock:
            if any(v.name == name and v.namespace == namespace and not v.removed for v in self.record.veths):
                return
            self.record.veths.append(VethEntry(name, namespace))
            self._save()

    def add_pid(self, pid: int, label: str = "", create_time: float | None = None) -> None:
        """Record a started process; its create time is looked up now unless given."""
        if create_time is None:
            create_time = process_create_time(pid)
        with self._lock:
            for i, p in enumerate(self.record.pids):
                if p.pid == pid and not p.removed and p.create_time == create_time:
                    if label and label != p.label:  # the same process again: keep the newer label
                        self.record.pids[i] = PidEntry(pid, create_time, label)
                        self._save()
                    return
            self.record.pids.append(PidEntry(pid, create_time, label))
            self._save()

    def remove_pid(self, pid: int) -> None:
        """The run reaped this process itself."""
        with self._lock:
            self.record.pids = [PidEntry(p.pid, p.create_time, p.label, True) if p.pid == pid else p
                                for p in self.record.pids]
            self._save()

    def close(self) -> None:
        """After a clean teardown: mark the record closed and drop the run from the index."""
        with self._lock:
            if self.record.closed:
                return
            self.record.closed = True
            _write_json(self.path, self.record.to_json())
            try:
                self.index_path.unlink()
            except FileNotFoundError:
                pass

    def __enter__(self) -> "Registry":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- finding and cleaning leftovers ------------------------------------------------------
def records(state: str | os.PathLike[str] | None = None) -> list[RunRecord]:
    """Every record in the index (live and dead runs), oldest first; unreadable ones are skipped."""
    directory = Path(state) if state is not None else state_dir()
    found = []
    try:
        paths = sorted(directory.glob("*.json"))
    except OSError:
        return []
    for path in paths:
        try:
            found.append(RunRecord.from_json(json.loads(path.read_text()), index_path=path))
        except (OSError, ValueError) as err:  # an empty file is a run that was claiming its id
            logger.warning("skipping %s: %s", path, err)
    return sorted(found, key=lambda r: r.created_at)


def leftovers(state: str | os.PathLike[str] | None = None) -> list[RunRecord]:
    """Records of runs whose harness process is gone: what ``testbed clean`` would remove."""
    return [r for r in records(state) if not r.harness_alive()]


@dataclass
class CleanReport:
    """What :func:`clean` did (or, with ``dry_run``, would do)."""

    run_id: str
    dry_run: bool
    killed: list[PidEntry] = field(default_factory=list)
    killed_in_namespace: list[tuple[int, str]] = field(default_factory=list)
    gone_pids: list[PidEntry] = field(default_factory=list)
    reused_pids: list[PidEntry] = field(default_factory=list)  # same pid, another process: left alone
    veths: list[str] = field(default_factory=list)
    namespaces: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        verb = "would " if self.dry_run else ""
        out = [f"run {self.run_id}:"]
        out += [f"  {verb}kill pid {p.pid} ({p.label or 'process'})" for p in self.killed]
        out += [f"  {verb}kill pid {pid} (left in namespace {ns})" for pid, ns in self.killed_in_namespace]
        out += [f"  {verb}delete veth {v}" for v in self.veths]
        out += [f"  {verb}delete namespace {n}" for n in self.namespaces]
        out += [f"  left alone pid {p.pid}: now another process" for p in self.reused_pids]
        out += [f"  error: {e}" for e in self.errors]
        if len(out) == 1:
            out[0] += " nothing left"
        return out


def clean(record: RunRecord, *, dry_run: bool = False, term_timeout: float = TERM_TIMEOUT_S) -> CleanReport:
    """Remove exactly what ``record`` lists and is still there; the harness must be dead."""
    from testbed.emu import kernel

    if record.harness_alive():
        raise RunError(f"run {record.run_id}: its harness (pid {record.harness_pid}) is still running")
    report = CleanReport(record.run_id, dry_run)
    namespaces, veths, pids = record.live()

    # 1. processes: exactly the recorded ones, only while pid and create time still match
    targets: list[tuple[PidEntry, psutil.Process]] = []
    for entry in pids:
        if process_create_time(entry.pid) is None:
            report.gone_pids.append(entry)
        elif not _same_process(entry.pid, entry.create_time):
            report.reused_pids.append(entry)
        else:
            try:
                targets.append((entry, psutil.Process(entry.pid)))
            except psutil.NoSuchProcess:
                report.gone_pids.append(entry)
    report.killed = [entry for entry, _ in targets]
    if not dry_run:
        _terminate([proc for _, proc in targets], term_timeout)

    # 2. anything still inside a recorded namespace would keep it (and its veths) alive
    for ns_name, inside in kernel.pids_in_namespaces([n.name for n in namespaces]).items():
        for pid in inside:
            if pid != os.getpid() and pid not in {e.pid for e, _ in targets}:
                report.killed_in_namespace.append((pid, ns_name))
    if not dry_run and report.killed_in_namespace:
        kernel.kill_pids([pid for pid, _ in report.killed_in_namespace])

    # 3. veths, then namespaces, that still exist
    by_namespace: dict[str | None, list[str]] = {}
    for veth in veths:
        by_namespace.setdefault(veth.namespace, []).append(veth.name)
    for ns_name, names in by_namespace.items():
        try:
            if dry_run:
                report.veths += [n for n in names if kernel.link_exists(n, ns_name)]
            else:
                report.veths += kernel.delete_links(names, ns_name)
        except KernelError as err:
            report.errors.append(str(err))
    for ns in namespaces:
        try:
            if kernel.namespace_exists(ns.name):
                report.namespaces.append(ns.name)
                if not dry_run:
                    kernel.delete_namespace(ns.name)
        except KernelError as err:
            report.errors.append(str(err))

    # 4. the records: the run directory says it was cleaned, the index forgets the run
    if not dry_run and not report.errors:
        _mark_cleaned(record)
        if record.index_path is not None:
            try:
                record.index_path.unlink()
            except FileNotFoundError:
                pass
    return report


def _terminate(procs: list[psutil.Process], timeout: float) -> None:
    """SIGTERM, wait, SIGKILL: through psutil, which re-checks each process's identity."""
    for proc in procs:
        try:
            proc.send_signal(signal.SIGTERM)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    alive = _wait_gone(procs, timeout)
    for proc in alive:
        try:
            proc.kill()
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    _wait_gone(alive, 2.0)


def _wait_gone(procs: list[psutil.Process], timeout: float) -> list[psutil.Process]:
    """Wait until each process has exited (a zombie counts: it holds no namespace); the rest."""
    deadline = time.monotonic() + timeout
    alive = list(procs)
    while alive:
        still = []
        for proc in alive:
            try:
                if proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE:
                    still.append(proc)
            except psutil.NoSuchProcess:
                pass
        alive = still
        if not alive or time.monotonic() >= deadline:
            break
        time.sleep(0.02)
    return alive


def _mark_cleaned(record: RunRecord) -> None:
    """Rewrite the run directory's record with everything marked removed, if it is still ours."""
    path = Path(record.run_dir) / FILE_NAME
    try:
        current = RunRecord.from_json(json.loads(path.read_text()))
    except (OSError, ValueError):
        return
    if current.run_id != record.run_id:
        return
    current.namespaces = [NamespaceEntry(n.name, True) for n in current.namespaces]
    current.veths = [VethEntry(v.name, v.namespace, True) for v in current.veths]
    current.pids = [PidEntry(p.pid, p.create_time, p.label, True) for p in current.pids]
    current.closed = True
    data = current.to_json()
    data["cleaned_at"] = time.time()
    try:
        _write_json(path, data)
    except OSError as err:
        logger.warning("could not update %s: %s", path, err)
