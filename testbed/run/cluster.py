"""A batch on a Dask distributed cluster: every run on a worker, its run directory back here.

    with Cluster(address) as c:          # InputError when no scheduler answers there
        c.run(specs, runner, done, on_state)

Each run is one task (:func:`testbed.run.remote.run_task`): the scenario's text goes with it,
the worker runs the mission (netns where it may, else process isolation, as ``auto`` does;
the row records which) and returns the row and the run directory as a tar archive with its
SHA-256. Here the archive is checked and unpacked atomically to the run directory the local
batch would have written. A worker that dies: the scheduler runs its tasks on another worker
(up to ``distributed.scheduler.allowed-failures`` deaths per task, then the run is a failed
row saying so); an archive that fails its checksum is asked for again, up to
:data:`MAX_ATTEMPTS` times. Lockstep runs are a function of scenario, strategy and seed, so
the rows are the local batch's.

Before it submits, every worker is asked for its code fingerprint
(:func:`testbed.run.remote.describe`): a worker that cannot import this package, or runs
other code, is an InputError naming it, before any run starts.

``cluster.json`` in the batch directory records, per run, the worker, the attempts and the
archive's size and checksum. Needs ``pip install '.[cluster]'`` (``distributed``) here and
on the workers, with this package importable there.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import tarfile
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from testbed import files
from testbed.errors import InputError, RunError
from testbed.run import remote

logger = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 10.0
WORKER_WAIT_S = 60.0  # a batch on a scheduler without a worker would wait for ever
MAX_ATTEMPTS = 3  # an archive that arrives damaged is asked for again, this often in all
POLL_S = 0.5

Done = Callable[[int, dict[str, Any]], None]
OnState = Callable[[int, int, int], None]  # (done, running, failed)


def available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def check_address(address: str) -> None:
    """InputError unless ``address`` is a scheduler address something listens on (tcp and
    tls: a plain connect first, which says refused or unknown host at once)."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.comm.registry import backends

    try:
        scheme, loc = parse_address(address)
        if scheme not in backends:
            raise ValueError(f"unknown protocol {scheme!r}, expected one of {', '.join(sorted(backends))}")
        host, port = parse_host_port(loc)
    except ValueError as err:
        raise InputError(f"--cluster {address!r}: not a scheduler address such as tcp://host:8786 ({err})") from None
    if scheme not in ("tcp", "tls"):
        return
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as err:
        reason = err.strerror or str(err) or err.__class__.__name__
        raise InputError(f"--cluster {address}: no Dask scheduler answers there ({reason})") from None


@dataclass
class _Run:
    index: int
    spec: Any
    attempts: int = 0
    workers: list[str] = field(default_factory=list)
    record: dict[str, Any] = field(default_factory=dict)


class Cluster:
    """A connection to a Dask scheduler for the length of one batch."""

    def __init__(self, address: str) -> None:
        self.address = address
        self.batch_id = uuid.uuid4().hex[:12]
        self.client: Any = None
        self.fingerprint = ""

    def __enter__(self) -> "Cluster":
        if not available():
            raise InputError("--cluster needs Dask's distributed package: pip install '.[cluster]'")
        from distributed import Client

        check_address(self.address)
        client = Client.__new__(Client)  # held before it connects: a failed connect is closed here, at once
        try:
            client.__init__(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as err:
            client.close()  # else its finaliser waits 20 s and prints a traceback
            raise InputError(f"--cluster {self.address}: no Dask scheduler answers there ({err})") from None
        self.client = client
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except TimeoutError:
            self.__exit__()
            raise InputError(f"--cluster {self.address}: no worker joined that scheduler within {WORKER_WAIT_S:.0f} s") from None
        self.fingerprint = remote.code_fingerprint()
        try:
            problems = worker_problems(client.run(remote.describe, on_error="return"), self.fingerprint)
        except Exception as err:  # the scheduler itself failed the probe
            problems = [f"the workers could not be asked for their code ({err.__class__.__name__}: {err})"]
        if problems:
            self.__exit__()
            raise InputError(f"--cluster {self.address}: " + "; ".join(problems))
        return self

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    # -- the batch ---------------------------------------------------------------------------
    def run(self, specs: list[Any], runner: Any, out: Path, done: Done, on_state: OnState | None = None) -> None:
        """Run every spec on the cluster; ``done(i, row)`` as each run's directory is here.
        KeyboardInterrupt: the running tasks are told to tear down, the others cancelled."""
        from distributed import Event, Queue

        texts = {s.topology_file: _read(s.topology_file) for s in specs}
        runs = [_Run(i, s) for i, s in enumerate(specs)]
        started_q = Queue(f"testbed-started-{self.batch_id}", client=self.client)
        stop = Event(f"testbed-stop-{self.batch_id}", client=self.client)
        futures: dict[Any, _Run] = {}
        running: set[int] = set()
        failed = finished = 0

        def submit(run: _Run) -> None:
            run.attempts += 1
            fut = self.client.submit(remote.run_task, run.spec, texts[run.spec.topology_file], runner, self.batch_id,
                                     run.attempts, self.fingerprint or None, key=f"testbed-{self.batch_id}-{run.index}-a{run.attempts}",
                                     pure=False, retries=1)
            futures[fut] = run

        by_dir = {r.spec.run_dir: r for r in runs}
        try:
            for run in runs:
                submit(run)
            while futures:
                ready = [f for f in futures if f.done()]  # a local look at each future's status
                if not ready:
                    time.sleep(POLL_S)
                for note in _drain(started_q):
                    run = by_dir.get(note.get("key"))
                    if run is not None:
                        run.workers.append(note.get("worker", "?"))
                        running.add(run.index)
                for fut in ready:
                    run = futures.pop(fut)
                    row = self._collect(fut, run, out)
                    fut.release()
                    if row is None:  # damaged on the way: ask again
                        submit(run)
                        continue
                    running.discard(run.index)
                    finished += 1
                    failed += bool(row["failed"])
                    done(run.index, row)
                if on_state is not None:
                    on_state(finished, len(running), failed)
        except BaseException:
            stop.set()  # the running tasks tear their runs down; the queued ones are cancelled
            self.client.cancel(list(futures), force=True)
            raise
        finally:
            self._record(out, runs)

    def _collect(self, fut: Any, run: _Run, out: Path) -> dict[str, Any] | None:
        """The row of a finished task, its run directory unpacked; None when the archive is
        damaged and another attempt is allowed."""
        from distributed import KilledWorker

        spec = run.spec
        try:
            result = fut.result()
        except KilledWorker as err:
            return _failed(spec, f"the cluster lost every worker that ran it ({err})")
        except Exception as err:  # the task raised (twice: it had one retry)
            return _failed(spec, f"cluster task failed: {err.__class__.__name__}: {err}")
        run.record = {"worker": result["worker"], "host": result["host"], "bytes": len(result["archive"]),
                      "sha256": result["sha256"], "task_seconds": result["seconds"]}
        if remote.sha256(result["archive"]) != result["sha256"]:
            logger.warning("%s: archive from %s failed its checksum (attempt %d)", spec.run_dir, result["worker"], run.attempts)
            if run.attempts < MAX_ATTEMPTS:
                return None
            return _failed(spec, f"its run directory arrived damaged {run.attempts} times (checksum)")
        if result["archive"]:
            unpack(result["archive"], Path(spec.run_dir), out)
        return result["row"]

    def _record(self, out: Path, runs: list[_Run]) -> None:
        try:
            files.write_json(out / "cluster.json", {
                "scheduler": self.address,
                "runs": [{"run_dir": Path(r.spec.run_dir).name, "attempts": r.attempts, "started_on": r.workers, **r.record}
                         for r in runs],
            })
        except OSError as err:
            logger.warning("cannot write %s: %s", out / "cluster.json", err)


def worker_problems(answers: dict[str, Any], fingerprint: str) -> list[str]:
    """One line per worker whose pre-flight answer (:func:`testbed.run.remote.describe`, or
    the exception it raised) shows it cannot give this machine's results."""
    problems = []
    for worker, answer in sorted(answers.items()):
        if isinstance(answer, BaseException):
            reason = " ".join(str(answer).split())  # the error stays one line
            problems.append(f"worker {worker} cannot run this package "
                            f"({answer.__class__.__name__}: {reason}; install it there: pip install -e '.[cluster]')")
        elif not isinstance(answer, dict) or answer.get("fingerprint") != fingerprint:
            theirs = answer.get("fingerprint", "?") if isinstance(answer, dict) else "?"
            where = answer.get("package", "?") if isinstance(answer, dict) else "?"
            problems.append(f"worker {worker} runs other code than this machine (fingerprint {str(theirs)[:12]} "
                            f"at {where}, here {fingerprint[:12]})")
    return problems


def unpack(archive: bytes, run_dir: Path, out: Path) -> None:
    """Unpack a run directory's archive into a temporary directory in ``out``, then rename it
    to ``run_dir``: a reader sees the whole directory or none of it."""
    import io

    tmp = Path(tempfile.mkdtemp(prefix=".incoming-", dir=out))
    try:
        with tarfile.open(fileobj=io.BytesIO(archive), mode="r:gz") as tar:
            names = {m.name.split("/", 1)[0] for m in tar.getmembers()}
            if names != {run_dir.name}:
                raise RunError(f"{run_dir}: the archive holds {sorted(names)}, not this run directory")
            tar.extractall(tmp, filter="data")  # no absolute paths, links out or devices
        os.replace(tmp / run_dir.name, run_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _failed(spec: Any, error: str) -> dict[str, Any]:
    from testbed.run import runs

    return runs.make_row(spec, {}, error, 0.0)


def _read(path: str) -> bytes:
    try:
        return files.read_bounded(path)
    except (OSError, ValueError) as err:
        raise InputError(f"{path}: cannot read the scenario ({err})") from None


def _drain(queue: Any) -> list[dict[str, Any]]:
    try:
        n = queue.qsize()
        return list(queue.get(batch=n)) if n else []
    except Exception as err:  # progress only: never lose a batch over it
        logger.debug("started queue: %s", err)
        return []
