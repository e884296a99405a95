"""One batch run on a cluster worker: scratch directory, a fresh interpreter, an archive back.

:func:`run_task` is what :mod:`testbed.run.cluster` submits to Dask. On the worker it writes
the scenario file into a scratch directory, runs :func:`testbed.run.runs.execute` in a new
interpreter (``python -m testbed.run.remote DIR``: a Dask worker's threads, event loop and
daemonic process are no place for a mission's namespaces and node processes), packs the run
directory as a gzipped tar with its SHA-256 and returns it with the row, paths rewritten to
the submitter's. The scratch directory is removed in every case.

:func:`describe` is the pre-flight probe: the worker's code fingerprint (every ``.py`` and
``.lp`` file of the packages a run executes), which the submitter compares with its own
before it submits, and which every task checks again (a worker may join later, or its code
change under it): other code would not give the local batch's results.

The interpreter stops its run (SIGTERM, which :func:`testbed.run.runs.execute` turns into
a clean teardown while the run executes) when the worker process that started it is gone,
and the task stops it when the batch's stop event is set. This module imports nothing of Dask at load time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import io
import json
import logging
import os
import pickle
import platform
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from testbed import files

logger = logging.getLogger(__name__)

PARENT_POLL_S = 0.5  # how often the run's interpreter checks that its worker is still there
STOP_POLL_S = 1.0  # how often the task checks the batch's stop event
TEARDOWN_GRACE_S = 10.0  # after SIGTERM, how long a run may take to tear down before SIGKILL
STDERR_TAIL = 400  # characters of a crashed interpreter's stderr kept in the error
PACKAGES = ("testbed", "agent", "asp")  # the code a run executes


class TaskError(RuntimeError):
    """The run's interpreter ended without a row (a crash, not a failed mission)."""


def pack(run_dir: Path) -> bytes:
    """The run directory as a gzipped tar whose single top-level entry is its name."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        tar.add(run_dir, arcname=run_dir.name)
    return buf.getvalue()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def code_fingerprint() -> str:
    """SHA-256 over the sources of :data:`PACKAGES` as they are on disk now (a run's fresh
    interpreter loads them from there, so nothing is cached)."""
    digest = hashlib.sha256()
    for name in PACKAGES:
        root = Path(importlib.import_module(name).__file__ or "").parent
        for path in sorted(root.rglob("*")):
            if path.suffix in (".py", ".lp") and path.is_file() and "__pycache__" not in path.parts:
                digest.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
                digest.update(path.read_bytes())
    return digest.hexdigest()


def describe() -> dict[str, str]:
    """What the submitter checks on every worker before a batch."""
    return {"fingerprint": code_fingerprint(), "python": platform.python_version(),
            "package": str(Path(importlib.import_module("testbed").__file__ or "").parent)}


def run_task(spec: Any, topology_text: bytes, runner: Any, batch_id: str, attempt: int,
             fingerprint: str | None = None) -> dict[str, Any]:
    """Run ``spec`` (a :class:`~testbed.run.runs.RunSpec` whose paths are the submitter's)
    here; return ``{"row", "archive", "sha256", "worker", "host", "seconds"}``. TaskError
    when this worker's code is not the submitter's ``fingerprint``."""
    from distributed import Event, Queue, get_worker  # only ever called inside a Dask worker

    worker = get_worker()
    if fingerprint is not None and (here := code_fingerprint()) != fingerprint:
        raise TaskError(f"worker {worker.address} runs other code than the submitter "
                        f"(fingerprint {here[:12]}, expected {fingerprint[:12]})")
    started = time.monotonic()
    Queue(f"testbed-started-{batch_id}").put({"key": spec.run_dir, "worker": worker.address, "attempt": attempt})
    stop = Event(f"testbed-stop-{batch_id}")
    scratch = Path(tempfile.mkdtemp(prefix="testbed-run-", dir=worker.local_directory))
    try:
        topo_file = scratch / Path(spec.topology_file).name
        topo_file.write_bytes(topology_text)
        local = dataclasses.replace(spec, topology_file=str(topo_file), run_dir=str(scratch / Path(spec.run_dir).name))
        row = _run_in_interpreter(scratch, local, runner, stop)
        row = {k: _submitters(v, local.run_dir, spec.run_dir) for k, v in row.items()}
        run_dir = Path(local.run_dir)
        archive = pack(run_dir) if run_dir.is_dir() else b""
        return {"row": row, "archive": archive, "sha256": sha256(archive), "worker": worker.address,
                "host": os.uname().nodename, "seconds": round(time.monotonic() - started, 3)}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def _submitters(value: Any, local: str, theirs: str) -> Any:
    """A row field with the scratch run directory replaced by the submitter's (error texts)."""
    return value.replace(local, theirs) if isinstance(value, str) else value


def _run_in_interpreter(scratch: Path, spec: Any, runner: Any, stop: Any) -> dict[str, Any]:
    import cloudpickle  # Dask's own dependency: pickles a runner defined anywhere

    files.write_json(scratch / "path.json", list(sys.path))
    (scratch / "task.pkl").write_bytes(cloudpickle.dumps({"spec": spec, "runner": runner}))
    with open(scratch / "stderr.txt", "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "testbed.run.remote", str(scratch)],
                                stdin=subprocess.DEVNULL, stdout=err, stderr=err, cwd=scratch)
        try:
            while proc.poll() is None:
                if stop.wait(timeout=STOP_POLL_S):  # the batch was interrupted: tear the run down
                    _stop(proc)
                    break
        except BaseException:
            _stop(proc)
            raise
    row_file = scratch / "row.json"
    if not row_file.is_file():
        tail = (scratch / "stderr.txt").read_text(errors="replace")[-STDERR_TAIL:].strip()
        raise TaskError(f"the run's process exited with status {proc.returncode} and no row: {tail}")
    return json.loads(row_file.read_text())


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(TEARDOWN_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# -- inside the run's own interpreter ----------------------------------------------------------
def _watch_parent(parent: int) -> None:
    """SIGTERM this process once the worker that started it is gone (killed, crashed)."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)


def main(scratch: str) -> int:
    from testbed.run import runs

    # sys.path first: the runner may live in a module that only the worker's path reaches.
    for entry in reversed(json.loads((Path(scratch) / "path.json").read_text())):
        if entry not in sys.path:
            sys.path.insert(0, entry)
    task = pickle.loads((Path(scratch) / "task.pkl").read_bytes())
    runs._worker_init()
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
    row = runs.execute(task["spec"], task["runner"])
    files.write_json(Path(scratch) / "row.json", row)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
