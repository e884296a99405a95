"""Entry point of a node process: read the config from the control channel, then serve."""

from __future__ import annotations

import argparse
import asyncio
import logging
import os
import signal
import sys
from typing import Any, Callable

from testbed.emu import protocol
from testbed.emu.control import AsyncControl, ControlClosed, report_loop_errors
from testbed.emu.procutil import die_with_parent


async def _main(fd: int, preloaded: tuple[str, Any] | None = None, confinement: dict[str, bool] | None = None) -> int:
    from testbed.emu.node.runtime import Node, NodeConfig

    control = await AsyncControl.from_fd(fd)
    try:
        msg = await control.recv(protocol.decoder(protocol.NodeConfig))
    except ControlClosed:
        return 1
    except protocol.ProtocolViolation as err:
        await control.send(protocol.Error(f"expected the node's configuration: {err}"))
        return 1
    if msg.mode == "realtime":
        from testbed.emu.procutil import realtime_priority

        realtime_priority(broker=False)
    try:
        config = NodeConfig.from_message(msg)
        # The zygote's parsed copy of the run's topology, if it is this run's file.
        same = preloaded is not None and preloaded[0] == os.path.abspath(config.run_dir / "topology.yaml")
        node = Node(config, control, topo=preloaded[1] if same else None, confinement=confinement)
        _PROFILE_NAME[0] = config.name
    except Exception as err:  # tell the harness why, in one line, rather than vanish
        await control.send(protocol.Error(f"{type(err).__name__}: {err}"))
        raise
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, lambda: [t.cancel() for t in asyncio.all_tasks(loop)])
    failed = fail_loudly(loop, control)
    try:
        await node.serve()
    except asyncio.CancelledError:
        pass
    return 1 if failed() else 0


def fail_loudly(loop: asyncio.AbstractEventLoop, control: AsyncControl) -> Callable[[], bool]:
    """Make an exception that escapes one of the node's callbacks (the radio's reader, a
    timer, a service) end the node at once, with one line to the harness; returns whether
    that happened. The node's state is no longer to be trusted, so it says why (the harness
    shows ``<node>: internal error: ...``; the traceback goes to its stderr) and stops: the
    run then ends with that line instead of taking the node for a failed radio."""
    return report_loop_errors(loop, control, "internal error", stop=True)


_PROFILE_NAME = ["node"]  # the node's name, once known (its pid is 1 in a PID namespace of its own)


def run_node(fd: int, preloaded: tuple[str, Any] | None = None, confinement: dict[str, bool] | None = None) -> int:
    """Serve as a node on the control socket ``fd`` (also called by the zygote after fork,
    with the run's topology it already parsed: ``(absolute path, Topology)``, and the
    namespaces it gave the process)."""
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr, format="%(name)s: %(message)s")
    profile_dir = os.environ.get("TESTBED_PROFILE_DIR")  # developers: cProfile every node
    if not profile_dir:
        return asyncio.run(_main(fd, preloaded, confinement))
    import cProfile

    with cProfile.Profile() as prof:
        status = asyncio.run(_main(fd, preloaded, confinement))
    # Written by the node's unprivileged user: the directory must let it.
    prof.dump_stats(os.path.join(profile_dir, f"node-{_PROFILE_NAME[0]}-{os.getpid()}.prof"))
    return status


def main() -> int:
    die_with_parent()
    parser = argparse.ArgumentParser(prog="testbed.emu.node")
    parser.add_argument("--control-fd", type=int, required=True)
    args = parser.parse_args()
    return run_node(args.control_fd)


if __name__ == "__main__":
    sys.exit(main())
