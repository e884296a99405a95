"""The broker process: the air's UDP socket, its clock, and its control channel.

Run as ``python -m testbed.emu.broker --control-fd N`` (or forked by the zygote). It does no
routing: it models the shared medium (:mod:`testbed.emu.air`). In ``lockstep`` mode it also
keeps every node's emulated time (:class:`testbed.emu.lockstep.Coordinator`): a :class:`Run`
runs the phase window by window and is answered by :class:`Ran` once it has run to its end.
In ``realtime`` mode the air follows the wall clock (:class:`testbed.emu.wallclock.WallClock`)
and frames are put on the air at the instant they arrive.

Control messages: :mod:`testbed.emu.protocol` (``ToBroker``); one handler per message type.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
import time
from typing import Any, Callable

from testbed.emu import lockstep, protocol, udp
from testbed.emu.air import Air, AirParams, AirRadio
from testbed.emu.control import AsyncControl, ControlClosed, report_loop_errors
from testbed.emu.wallclock import WallClock
from testbed.net import frames

RECV_BATCH = 512  # datagrams read per readiness callback
RESEND_CHECK_S = 0.25  # wall seconds between looks for lockstep windows to send again
_SYNC = int(frames.Kind.SYNC)


class Broker:
    """The broker's state: socket, air, and the driver of its time (lockstep or realtime)."""

    def __init__(self, control: AsyncControl) -> None:
        self.control = control
        self.air: Air | None = None
        self.sock: Any = None
        self.log: Any = None
        self.mode = "lockstep"
        self.coordinator: lockstep.Coordinator | None = None
        self.clock: WallClock | None = None  # realtime only
        self.stopped = asyncio.Event()
        self._timer: asyncio.TimerHandle | None = None
        self._run_step = -1
        self._t = 0.0  # lockstep: where the last phase ended (or the current one will)
        self._stuck_reported = False
        self.handlers: dict[type, Callable[[Any], Any]] = {
            protocol.BrokerConfig: self.configure,
            protocol.Register: self.register,
            protocol.AirState: self.state,
            protocol.Run: self.run,
            protocol.Dead: self.dead,
            protocol.GetStats: self.stats,
            protocol.Stop: self.stop,
        }

    # -- control ---------------------------------------------------------------------------
    def configure(self, msg: protocol.BrokerConfig) -> protocol.Message:
        if self.air is not None:
            raise ValueError("already configured")
        params = AirParams(msg.range, msg.bandwidth_kbps, msg.delay_ms, msg.loss, msg.loss_edge, msg.queue_kb)
        radios = {name: {"id": e.id, "key": e.key, "addr": e.addr} for name, e in msg.radios.items()}
        sock = udp.bound_socket(msg.bind[0], msg.bind[1])
        try:
            self.air = Air(radios, params, msg.seed)
        except BaseException:
            sock.close()
            raise
        self.sock, self.mode = sock, msg.mode
        send = sock.sendto
        if self.mode == "lockstep":
            window = lockstep.lookahead(params.delay_s, frames.MIN_FRAME, params.bandwidth_kbps)
            self.coordinator = lockstep.Coordinator(self.air, send, window)
            self._timer = asyncio.get_running_loop().call_later(RESEND_CHECK_S, self._resend_check)
        else:
            from testbed.emu.procutil import realtime_priority

            realtime_priority(broker=True)
            self.clock = WallClock(msg.time_scale)
            self.clock.add_listener(self._pump)
            self.air.deliver_to(self._send_now)
        asyncio.get_running_loop().add_reader(sock.fileno(), self._readable)
        addr = sock.getsockname()[:2]
        if msg.log:
            from testbed.emu.eventlog import EventLog

            self.log = EventLog(msg.log, "@broker")
            self.log.emit("start", t=0.0, step=-1, role="broker", mode=self.mode)
        return protocol.Ready((addr[0], addr[1]))

    def _configured(self) -> Air:
        if self.air is None:
            raise ValueError("the broker is not configured yet")
        return self.air

    def register(self, msg: protocol.Register) -> protocol.Message:
        self._configured().register(msg.radios)
        return protocol.Registered()

    def state(self, msg: protocol.AirState) -> protocol.Message | None:
        self._configured().set_state(msg.step, msg.positions, msg.up)
        return protocol.Stated(msg.step) if msg.ack else None

    def run(self, msg: protocol.Run) -> None:
        air = self._configured()
        air.step = self._run_step = msg.step
        if self.coordinator is not None:
            self._t = msg.t1
            unknown = [n for n in msg.nodes if n not in air.by_name or air.by_name[n].addr is None]
            if unknown:
                raise ValueError(f"run: unknown or unregistered nodes {unknown}")
            self.coordinator.start_phase(msg.t0, msg.t1, msg.nodes, self._phase_ended)
            self.coordinator.mark_sent(time.monotonic())
        else:
            assert self.clock is not None
            air.phase_end = msg.t1
            self.clock.run(msg.t0, msg.t1)

    def _phase_ended(self, windows: int) -> None:
        asyncio.get_running_loop().create_task(self.control.send(protocol.Ran(self._run_step, self._t, windows)))

    def dead(self, msg: protocol.Dead) -> None:
        if self.coordinator is not None:
            for name in msg.names:
                self.coordinator.dead(name)

    def stats(self, msg: protocol.GetStats) -> protocol.Message:
        air = self._configured()
        now = self._t if self.coordinator is not None else self.clock.now()  # type: ignore[union-attr]
        stats = air.stats(now)
        # Datagrams lost before the broker could read them: a run short of CPU shows here.
        stats["global"]["kernel_dropped"] = udp.kernel_drops(self.sock) if self.sock is not None else None
        if self.coordinator is not None:
            c = self.coordinator
            stats["lockstep"] = {"windows": c.windows_run, "grants": c.grants, "resends": c.resends}
        return protocol.Stats(stats)

    def stop(self, msg: protocol.Stop) -> None:
        self.stopped.set()

    # -- the socket ------------------------------------------------------------------------
    def _readable(self) -> None:
        recv, air, coord = self.sock.recvfrom, self.air, self.coordinator
        assert air is not None
        for _ in range(RECV_BATCH):
            try:
                data, addr = recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. an ICMP error reported on the socket
                air.glob["recv_errors"] += 1
                continue
            air.datagrams += 1
            try:
                try:
                    parts = frames.split(data) or [data]  # an empty datagram is malformed too
                except frames.FrameError:
                    parts = [data]  # accept() counts it as malformed
                for part in parts:
                    a = air.accept(part, addr)
                    if a is None:
                        continue
                    if coord is not None:
                        coord.done(a) if a.kind == _SYNC else coord.frame(a)
                    elif a.kind != _SYNC:
                        assert self.clock is not None
                        air.transmit(a, self.clock.now())
            except Exception as err:  # never let one datagram take the air down
                air.glob["internal_errors"] += 1
                if air.glob["internal_errors"] == 1:
                    print(f"broker: internal error on a datagram: {err!r}", file=sys.stderr)
        if coord is not None:
            coord.poll()
            coord.mark_sent(time.monotonic())
        else:
            self._pump()

    def _resend_check(self) -> None:
        assert self.coordinator is not None
        stuck = self.coordinator.resend_due(time.monotonic())
        if stuck and not self._stuck_reported:
            # Alive (the harness would have said otherwise) but silent: the run cannot go on.
            self._stuck_reported = True
            message = f"lockstep: {', '.join(sorted(stuck))} did not answer window {self.coordinator.window} " \
                      f"within {lockstep.STALL_S:.0f} s"
            asyncio.get_running_loop().create_task(self.control.send(protocol.Error(message)))
        self._timer = asyncio.get_running_loop().call_later(RESEND_CHECK_S, self._resend_check)

    # -- realtime --------------------------------------------------------------------------
    def _send_now(self, receiver: AirRadio, t: float, data: bytes) -> None:
        try:
            self.sock.sendto(lockstep.encode_deliver(0, 0, t, data), receiver.addr)
        except OSError:  # a full socket buffer or an unreachable receiver: lost in the air
            assert self.air is not None
            self.air.glob["send_errors"] += 1

    def _pump(self) -> None:
        """Realtime: carry out what the wall clock has reached, then wait for the next event."""
        clock, air = self.clock, self.air
        assert clock is not None and air is not None
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        now = clock.now()
        air.run_until(math.nextafter(now, math.inf))
        nxt = min(air.finishes.next_time(), air.deliveries.next_time())
        when = clock.wall_deadline(nxt) if math.isfinite(nxt) else None
        if when is not None:
            self._timer = asyncio.get_running_loop().call_at(when, self._pump)

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        if self.sock is not None:
            try:
                asyncio.get_running_loop().remove_reader(self.sock.fileno())
            except RuntimeError:
                pass
            self.sock.close()
            self.sock = None
        if self.log is not None:
            self.log.emit("stop", t=self._t if self.coordinator else 0.0, step=self._run_step)
            self.log.close()
            self.log = None


async def serve(control: AsyncControl) -> None:
    """Answer control messages until :class:`Stop` or until the harness goes away."""
    broker = Broker(control)
    dec = protocol.decoder(protocol.ToBroker)
    # The air's state is no longer to be trusted after such an error: the harness ends the run.
    report_loop_errors(asyncio.get_running_loop(), control, "internal error in the air", stop=False)
    try:
        while not broker.stopped.is_set():
            try:
                msg = await control.recv(dec)
            except ControlClosed:
                return  # the harness is gone: so is the air
            except protocol.ProtocolViolation as err:
                await control.send(protocol.Error(f"unreadable control message: {err}"))
                continue
            try:
                reply = broker.handlers[type(msg)](msg)
            except (KeyError, TypeError, ValueError, RuntimeError, OSError) as err:
                reply = protocol.Error(f"{msg.__struct_config__.tag}: {err.__class__.__name__}: {err}")
            if reply is not None:
                await control.send(reply)
    finally:
        broker.close()
        control.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m testbed.emu.broker", description="the emulated air (UDP)")
    parser.add_argument("--control-fd", type=int, required=True, help="inherited control socket")
    args = parser.parse_args(argv)
    try:
        os.fstat(args.control_fd)
    except OSError:
        parser.error(f"--control-fd {args.control_fd} is not an open file descriptor")

    async def run() -> None:
        await serve(await AsyncControl.from_fd(args.control_fd))

    try:
        asyncio.run(run())
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
