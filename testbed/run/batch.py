"""Headless experiments: many missions, one run directory each, one table of results.

    plan_runs(topologies, strategies, repeat, out)  validate everything, name every run
    run_batch(topologies, ..., runner=None)         execute them, in worker processes
    summarize(rows)                                  per scenario x strategy: means, min, max

A batch directory holds ``<scenario>-<strategy>-r<k>/`` (one run directory per run, as
``testbed up`` writes it), ``results.csv`` and ``results.json`` (``{"runs": [row, ...]}``,
columns :data:`COLUMNS`). Repeats run with the topology's own seed: in lockstep mode they
must agree, so repeats measure reproducibility, not variance of the scenario.

The runner is ``mission.run`` by default; tests pass any picklable callable with the same
signature ``runner(topology_file, strategy, isolation, out) -> results dict`` (or set
:data:`DEFAULT_RUNNER`). A run that raises :class:`~testbed.errors.RunError` is a failed row,
and the batch goes on. Interrupting the batch (Ctrl-C, SIGTERM) cancels the runs not yet
started, asks every worker to tear its run down (SIGTERM, which a worker turns into
``KeyboardInterrupt`` so that the run's context managers clean up) and kills stragglers.
"""

from __future__ import annotations

import contextlib
import csv
import io
import logging
import multiprocessing
import os
import signal
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from testbed import constants, files
from testbed.errors import InputError
from testbed.model import generate, topology
from testbed.run.runs import (  # noqa: F401 - re-exported: a batch's rows and runs
    COLUMNS,
    Runner,
    RunSpec,
    _interrupted_row,
    _worker_init,
    execute,
    make_row,
    mission_runner,
)

logger = logging.getLogger(__name__)

# kept in sync with testbed.run.mission (importing it here would load the whole emulator)
STRATEGIES = constants.STRATEGIES
ISOLATIONS = constants.ISOLATIONS

TEARDOWN_GRACE_S = 4.0  # after SIGTERM, how long a worker may take to tear its run down

DEFAULT_RUNNER: Runner = mission_runner


@dataclass
class BatchResult:
    out: Path
    rows: list[dict[str, Any]]
    interrupted: bool = False

    @property
    def failed(self) -> int:
        return sum(1 for r in self.rows if r["failed"])


# -- planning --------------------------------------------------------------------------
def parse_strategies(text: str | Sequence[str]) -> list[str]:
    """``"aware,unaware"`` -> ["aware", "unaware"]; InputError on an unknown or repeated name."""
    names = [s.strip() for s in text.split(",")] if isinstance(text, str) else [s.strip() for s in text]
    if not names or any(not n for n in names):
        raise InputError(f"--strategies {_joined(text)!r}: expected a comma-separated list of {', '.join(STRATEGIES)}")
    for n in names:
        if n not in STRATEGIES:
            raise InputError(f"--strategies: unknown strategy {n!r}, expected one of {', '.join(STRATEGIES)}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"--strategies: {dup[0]!r} given twice")
    return names


def parse_replanning(text: str | Sequence[str]) -> list[str]:
    """``"isolated,joint"`` -> ["isolated", "joint"]; InputError on an unknown or repeated mode."""
    names = [s.strip() for s in text.split(",")] if isinstance(text, str) else [s.strip() for s in text]
    modes = ", ".join(constants.REPLANNING)
    if not names or any(not n for n in names):
        raise InputError(f"--replanning {_joined(text)!r}: expected a comma-separated list of {modes}")
    for n in names:
        if n not in constants.REPLANNING:
            raise InputError(f"--replanning: unknown mode {n!r}, expected one of {modes}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"--replanning: {dup[0]!r} given twice")
    return names


def _joined(text: str | Sequence[str]) -> str:
    return text if isinstance(text, str) else ",".join(text)


def plan_runs(
    topologies: Sequence[str | Path],
    strategies: str | Sequence[str],
    repeat: int,
    out: str | Path,
    isolation: str = "auto",
    replanning: str | Sequence[str] = (constants.DEFAULT_REPLANNING,),
) -> list[RunSpec]:
    """Validate every input and name every run, before anything runs or is written.

    A run directory is ``<scenario>-<strategy>-r<k>``, with ``-<mode>`` before ``-r<k>`` for a
    replanning mode other than the default.
    """
    if not topologies:
        raise InputError("no topology given")
    names = parse_strategies(strategies)
    modes = parse_replanning(replanning)
    if isolation not in ISOLATIONS:
        raise InputError(f"--isolation {isolation!r}: expected one of {', '.join(ISOLATIONS)}")
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
        raise InputError(f"--repeat {repeat!r}: expected a whole number >= 1")
    out = Path(out)
    loaded: list[tuple[str, topology.Topology]] = []
    seen: dict[str, str] = {}
    for file in topologies:
        topo = topology.load(file)  # TopologyError names the file, the key and the value
        if topo.name in seen:
            raise InputError(f"{file}: scenario {topo.name!r} is also the scenario of {seen[topo.name]} (run directories would clash)")
        seen[topo.name] = str(file)
        loaded.append((str(file), topo))
    runs = []
    for file, topo in loaded:
        for strategy in names:
            for mode in modes:
                tag = "" if mode == constants.DEFAULT_REPLANNING else f"-{mode}"
                for k in range(1, repeat + 1):
                    runs.append(
                        RunSpec(
                            topology_file=str(Path(file).resolve()),
                            scenario=topo.name,
                            strategy=strategy,
                            repeat=k,
                            seed=topo.seed,
                            run_dir=str(out / f"{topo.name}-{strategy}{tag}-r{k}"),
                            isolation=isolation,
                            replanning=mode,
                            group=generate.class_of(topo.description) or topo.name,
                        )
                    )
    return runs


def check_out(out: str | Path) -> Path:
    """Refuse an existing non-empty directory (a batch never overwrites one)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"--out {out}: exists and is not an empty directory (a batch never overwrites results)")
    return out


# -- the batch -------------------------------------------------------------------------------
def run_batch(
    topologies: Sequence[str | Path],
    strategies: str | Sequence[str] = ("aware", "unaware"),
    repeat: int = 1,
    workers: int = 1,
    out: str | Path = "batch",
    isolation: str = "auto",
    runner: Runner | None = None,
    replanning: str | Sequence[str] = (constants.DEFAULT_REPLANNING,),
    on_result: Callable[[dict[str, Any], int, int], None] | None = None,
    plots: bool = True,
    cluster: str | None = None,
    on_state: Callable[[int, int, int], None] | None = None,
) -> BatchResult:
    """Plan, run and record a batch; return its rows (in plan order).

    ``workers >= 1`` runs each mission in a worker process (``spawn``, so that nothing of
    the parent's threads or sockets leaks into a run); ``workers=0`` runs them one after the
    other in this process (tests, debugging). ``on_result(row, done, total)`` is called in
    this process as each run finishes. KeyboardInterrupt propagates after the workers are
    stopped and the finished runs recorded. ``cluster`` (a Dask scheduler's address) runs
    every mission on that cluster's workers instead (:mod:`testbed.run.cluster`), with
    ``on_state(done, running, failed)`` as the runs start and finish.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise InputError(f"--workers {workers!r}: expected a whole number >= 1")
    specs = plan_runs(topologies, strategies, repeat, out, isolation, replanning)
    out = check_out(out)
    with contextlib.ExitStack() as stack:
        remote = None
        if cluster is not None:  # connected before --out is created: a scheduler that is not there writes nothing
            from testbed.run.cluster import Cluster

            remote = stack.enter_context(Cluster(cluster))
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"--out {out}: cannot create it ({err.strerror})") from None
        return _run_all(specs, out, runner, workers, remote, on_result, on_state, plots)


def _run_all(specs: list[RunSpec], out: Path, runner: Runner | None, workers: int, remote: Any,
             on_result: Callable[[dict[str, Any], int, int], None] | None,
             on_state: Callable[[int, int, int], None] | None, plots: bool) -> BatchResult:
    runner = runner if runner is not None else DEFAULT_RUNNER
    rows: dict[int, dict[str, Any]] = {}

    def done(i: int, row: dict[str, Any]) -> None:
        rows[i] = row
        if on_result is not None:
            on_result(row, len(rows), len(specs))

    try:
        with _stop_signals_interrupt():
            if remote is not None:
                remote.run(specs, runner, out, done, on_state)
            elif workers == 0:
                for i, spec in enumerate(specs):
                    done(i, execute(spec, runner))
            else:
                _run_pool(specs, runner, workers, done)
    except KeyboardInterrupt:
        result = BatchResult(out, [rows.get(i) or _interrupted_row(s) for i, s in enumerate(specs)], interrupted=True)
        write_results(result)
        raise
    result = BatchResult(out, [rows[i] for i in range(len(specs))])
    write_results(result)
    from testbed.report import statistics

    statistics.write(result.rows, out)
    if plots:
        from testbed.report import gainplots
        from testbed.report import plots as plotting

        plotting.performance(result.rows, out / "performance.png")
        for metric in plotting.METRICS:
            plotting.performance(result.rows, out / f"{metric}.png", metrics=(metric,))
        gainplots.write(result.rows, out)
    return result


@contextlib.contextmanager
def _stop_signals_interrupt() -> Any:
    """SIGTERM and SIGINT unwind the batch (in the main thread, where handlers live), as
    they do ``testbed up``: also when the batch was started with SIGINT ignored, as a
    shell starts a background job, so that Ctrl-C or ``kill -INT`` still tears it down."""
    if not _main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _parent_stop) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _run_pool(specs: list[RunSpec], runner: Runner, workers: int, done: Callable[[int, dict], None]) -> None:
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=min(workers, len(specs)), mp_context=ctx, initializer=_worker_init)
    try:
        futures: dict[Future, int] = {pool.submit(execute, spec, runner): i for i, spec in enumerate(specs)}
        pending = set(futures)
        while pending:
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in finished:
                i = futures[fut]
                try:
                    row = fut.result()
                except Exception as err:  # the worker process itself died (BrokenProcessPool, ...)
                    row = make_row(specs[i], {}, f"worker died: {err.__class__.__name__}: {err}", 0.0)
                done(i, row)
        pool.shutdown(wait=True)
    except BaseException:
        _stop_pool(pool)
        raise


def _parent_stop(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # unwinds run_batch: the workers are stopped, finished runs recorded


def _stop_pool(pool: ProcessPoolExecutor) -> None:
    """Cancel what has not started, SIGTERM the workers (they tear their runs down), then
    SIGKILL whatever is still there after the grace period."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        _signal(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + TEARDOWN_GRACE_S
    for p in procs:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.is_alive():
            _signal(p.pid, signal.SIGKILL)
            p.join(1.0)


def _signal(pid: int | None, sig: int) -> None:
    if pid is None:
        return
    try:
        os.kill(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


# -- results -----------------------------------------------------------------------------------
def write_results(result: BatchResult) -> None:
    """results.json and results.csv, each written atomically."""
    data: dict[str, Any] = {"runs": result.rows}
    if result.interrupted:
        data["interrupted"] = True
    files.write_json(result.out / "results.json", data)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in result.rows:
        writer.writerow({k: _csv(row.get(k)) for k in COLUMNS})
    files.write_bytes(result.out / "results.csv", buf.getvalue().encode())


def _csv(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return value


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a batch's results.json."""
    data = files.read_json(path, "batch results")
    if not isinstance(data, dict) or not isinstance(data.get("runs"), list):
        raise InputError(f"{path}: not batch results (expected an object with a 'runs' list)")
    return data["runs"]
