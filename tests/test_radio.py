"""The node's transmitter on its timeline: frames leave at their paced departure instants,
stamped with them, and a frame that may leave sooner (a picture chunk behind throttled
background) does not wait for the next background departure. No wall clock: the radio is
granted one lockstep window and its bundle is read back."""

from __future__ import annotations

from testbed.emu import lockstep
from testbed.emu.node.radio import Radio
from testbed.emu.timeline import Timeline
from testbed.net import frames
from testbed.net.middleware import Scheduler, TrafficClass

KEY = b"k" * 32
BROKER = ("127.0.0.1", 9)


class FakeTransport:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def sendto(self, data: bytes, addr: tuple) -> None:
        assert addr == BROKER
        self.sent.append(data)

    def close(self) -> None:
        pass


def _radio(throttled: bool) -> tuple[Radio, Timeline, FakeTransport]:
    timeline = Timeline()
    sched = Scheduler(100.0, 100_000, True, background_share=0.1)  # 1250 B: 0.1 s of air
    sched.set_mission_window(throttled)
    radio = Radio(1, KEY, BROKER, timeline, sched, lambda f: None)
    transport = FakeTransport()
    radio.transport = transport  # type: ignore[assignment]
    return radio, timeline, transport


def _window(radio: Radio, transport: FakeTransport, window: int, horizon: float) -> list[frames.Frame]:
    """Grant ``window`` up to ``horizon``; the frames of the node's answer, DONE last."""
    transport.sent.clear()
    radio._datagram(lockstep.encode_grant(window, horizon, 0), BROKER)
    return [frames.decode(part, lambda src: KEY) for d in transport.sent for part in frames.split(d)]


def test_a_mission_frame_does_not_wait_for_the_throttled_backgrounds_timer():
    radio, timeline, transport = _radio(throttled=True)
    payload = bytes(1250 - frames.MIN_FRAME)
    for _ in range(3):  # background; throttled, one leaves now and the next a second later
        radio.send(frames.Kind.DATA, 2, payload, TrafficClass.BACKGROUND)
    timeline.call_at(0.2, radio.send, frames.Kind.DATA, 2, payload[:100], TrafficClass.MISSION)
    out = _window(radio, transport, 1, 5.0)
    air = [(f.t, len(f.payload)) for f in out if f.kind == frames.Kind.DATA]
    assert [size for _, size in air] == [len(payload), 100, len(payload), len(payload)]
    assert air[0][0] == 0.0
    assert air[1][0] == 0.2  # when it was queued, not when the background timer fires (t = 1.0)
    assert abs(air[2][0] - 1.0) < 1e-9  # the background that follows keeps its tenth of the rate
    assert abs(air[3][0] - 2.0) < 1e-9


def test_done_reports_the_frames_sent_and_the_next_event():
    radio, timeline, transport = _radio(throttled=False)
    payload = bytes(1250 - frames.MIN_FRAME)
    for _ in range(3):
        radio.send(frames.Kind.DATA, 2, payload, TrafficClass.MISSION)  # 0.1 s of air each
    out = _window(radio, transport, 1, 0.15)  # the second leaves at 0.1, the third at 0.2
    done = out[-1]
    assert done.kind == frames.Kind.SYNC and [f.kind for f in out[:-1]] == [frames.Kind.DATA] * 2
    d = lockstep.decode_done(done.payload)
    assert (d.window, d.frames) == (1, 2)
    assert abs(d.next - 0.2) < 1e-9  # the third frame's departure
    assert [f.seq for f in out[:-1]] == [1, 2] and done.seq == 1  # DONE is numbered by its window
    # Granted the same window again (the broker lacks part of it): the same datagrams again.
    before = list(transport.sent)
    radio._datagram(lockstep.encode_grant(1, 0.15, 0), BROKER)
    assert transport.sent[len(before):] == before
    assert timeline.now == 0.15  # and nothing was run twice


def test_deliveries_run_at_their_stamped_time_before_the_horizon():
    seen: list[tuple[float, int]] = []
    timeline = Timeline()
    radio = Radio(1, KEY, BROKER, timeline, Scheduler(512.0, 100_000, True), lambda f: seen.append((timeline.now, f.seq)))
    radio.transport = FakeTransport()  # type: ignore[assignment]
    frame = frames.encode(frames.Frame(frames.Kind.HELLO, 2, frames.BROADCAST, 7, b"x", 0.25), b"other" * 7)
    later = frames.encode(frames.Frame(frames.Kind.HELLO, 2, frames.BROADCAST, 8, b"y", 0.5), b"other" * 7)
    data = lockstep.encode_deliver(3, 1, 0.5055, later) + lockstep.encode_deliver(3, 0, 0.2555, frame)
    radio._datagram(data, BROKER)
    assert seen == []  # no grant yet
    radio._datagram(lockstep.encode_grant(3, 0.6, 2), BROKER)
    assert seen == [(0.2555, 7), (0.5055, 8)]
    radio._datagram(lockstep.encode_grant(4, 0.7, 0), ("10.0.0.9", 1))  # not the broker
    assert radio.counters["dropped_foreign"] == 1 and timeline.now == 0.6
