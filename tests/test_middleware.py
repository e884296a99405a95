"""The transmit scheduler: pacing, drop-tail, priorities, throttling; the plan's windows."""

import pytest
from test_transfer_sim import InboxNode, Net

from testbed.model.camera import take_picture
from testbed.net.middleware import Scheduler, TrafficClass
from testbed.net.traffic import CbrSink, CbrSource
from testbed.net.transfer import Sender

C, M, B = TrafficClass.CONTROL, TrafficClass.MISSION, TrafficClass.BACKGROUND


def drain_times(s: Scheduler, until: float, dt: float = 0.001) -> list[tuple[float, bytes]]:
    out, t = [], 0.0
    while t <= until:
        while (f := s.dequeue(t)) is not None:
            out.append((round(t, 6), f))
        t += dt
    return out


def test_pacing_holds_the_rate_whatever_the_polling_period():
    for dt in (0.0005, 0.003, 0.05):
        s = Scheduler(100.0, 100_000, False)
        for _ in range(20):
            s.enqueue(bytes(1250), M)  # 0.1 s each at 100 kbit/s
        sent = drain_times(s, 1.0, dt)
        # 20 frames need 2 s of air: by t=1.0 about 10 have left (+1 for the one starting at 1.0)
        assert 10 <= len(sent) <= 11, dt
        assert s.stats.classes[M].sent == len(sent)


def test_next_departure():
    s = Scheduler(80.0, 10_000, False)
    assert s.next_departure(0.0) is None
    s.enqueue(bytes(1000), M)
    s.enqueue(bytes(1000), M)
    assert s.next_departure(0.0) == 0.0
    assert s.dequeue(0.0) is not None
    assert s.dequeue(0.05) is None  # busy: 1000 bytes at 80 kbit/s take 0.1 s
    assert s.next_departure(0.05) == pytest.approx(0.1)
    assert s.dequeue(0.1) is not None and s.next_departure(0.2) is None


def test_idle_time_is_not_saved_up_as_a_burst():
    s = Scheduler(80.0, 10_000, False)
    s.enqueue(bytes(1000), M)
    s.dequeue(0.0)
    for _ in range(3):
        s.enqueue(bytes(1000), M)
    assert s.dequeue(10.0) is not None and s.dequeue(10.0) is None


def late_polls(s: Scheduler, frames: int, lateness: float) -> float:
    """Poll like a node whose timer wakes ``lateness`` after each departure it asked for;
    return when the scheduler offered the last of ``frames`` queued frames."""
    t, sent = 0.0, 0
    while sent < frames:
        while s.dequeue(t) is not None:
            sent += 1
        nxt = s.next_departure(t)
        if nxt is None:
            break
        t = nxt + lateness
    return t - lateness


def test_burst_slack_recovers_the_air_time_late_timers_lose():
    # 1250-byte frames take 0.1 s at 100 kbit/s; the timer always fires 0.15 s late, longer
    # than a frame's air time (at 512 kbit/s a full frame takes 22 ms, and 2 ms of wall time
    # late is 20 ms emulated at time_scale 10). Being late by less than one frame costs
    # nothing even without slack.
    exact, slack = Scheduler(100.0, 100_000, False), Scheduler(100.0, 100_000, False, burst_bytes=2500)
    for s in (exact, slack):
        for _ in range(50):
            s.enqueue(bytes(1250), M)
    # Without slack each late wake-up restarts the schedule (0.25 s per frame instead of 0.1);
    # with it the 50 frames leave back to back in 5 s of air time.
    assert late_polls(exact, 50, 0.15) > 12.0
    assert late_polls(slack, 50, 0.15) <= 49 * 0.1 + 1e-9


def test_burst_slack_never_runs_ahead_of_the_rate_by_more_than_the_burst():
    s = Scheduler(100.0, 100_000, False, burst_bytes=2500)
    for _ in range(20):
        s.enqueue(bytes(1250), M)
    sent = drain_times(s, 1.0, 0.001)
    # 1 s of air carries 10 frames (+1 starting at 1.0); the slack adds at most 2 frames.
    assert 11 <= len(sent) <= 13
    assert s.next_departure(1.0) == pytest.approx(len(sent) * 0.1 - 0.2)
    with pytest.raises(ValueError):
        Scheduler(100.0, 1000, False, burst_bytes=-1)


def test_fifo_is_one_queue_in_arrival_order_with_drop_tail():
    s = Scheduler(1000.0, 3000, False)
    assert s.enqueue(b"b" * 1000, B, flow="video")
    assert s.enqueue(b"m" * 1000, M)
    assert s.enqueue(b"c" * 1000, C)
    assert not s.enqueue(b"c" * 10, C)  # full: even control is dropped, at the tail
    assert [f[:1] for _, f in drain_times(s, 1.0)] == [b"b", b"m", b"c"]
    assert s.stats.classes[C].dropped == 1 and s.stats.classes[C].enqueued == 2
    assert s.stats.flows["video"].sent == 1 and s.stats.classes[B].bytes == 1000


def test_mission_aware_is_strict_priority():
    s = Scheduler(1000.0, 100_000, True)
    for tag, tc in ((b"b", B), (b"m", M), (b"b", B), (b"c", C), (b"m", M), (b"c", C)):
        s.enqueue(tag * 100, tc)
    assert [f[:1] for _, f in drain_times(s, 1.0)] == [b"c", b"c", b"m", b"m", b"b", b"b"]


def test_mission_aware_pushes_out_background_when_full_never_the_reverse():
    s = Scheduler(1000.0, 3000, True)
    for _ in range(3):
        assert s.enqueue(b"b" * 1000, B)
    assert s.enqueue(b"m" * 1500, M)  # pushes out the two newest background frames
    assert s.stats.classes[B].dropped == 2 and s.queued_bytes == 2500
    assert not s.enqueue(b"b" * 600, B)  # background cannot push out anything
    assert s.enqueue(b"c" * 1500, C)  # control pushes out the last background frame
    assert s.stats.classes[B].dropped == 4
    assert not s.enqueue(b"m" * 100, M)  # only control above it: nothing lower to push out
    assert [f[:1] for _, f in drain_times(s, 1.0)] == [b"c", b"m"]


def test_a_frame_s_tag_comes_back_when_it_leaves_and_never_for_one_pushed_out():
    # The radio's airtime accounting names each frame by its tag: only frames that leave count.
    s = Scheduler(1000.0, 3000, True)
    for i in range(3):
        assert s.enqueue(b"b" * 1000, B, tag=f"bg{i}")
    assert s.enqueue(b"m" * 1500, M, tag="chunk")  # pushes out bg1 and bg2
    tags = [out[1] for t in (10.0, 11.0, 12.0) if (out := s.dequeue_tagged(t)) is not None]  # paced: 1 s apart
    assert tags == ["chunk", "bg0"]
    assert s.enqueue(b"c" * 10, C) and s.dequeue_tagged(20.0) == (b"c" * 10, None)


def test_background_is_throttled_to_its_share_during_a_mission_window():
    s = Scheduler(1000.0, 1_000_000, True, background_share=0.1)
    for _ in range(200):
        s.enqueue(bytes(1000), B)
    s.set_mission_window(True)
    sent = drain_times(s, 2.0)
    # 10 % of 1000 kbit/s for 2 s = 25 frames of 1000 bytes (+1 at t=0)
    assert 24 <= len(sent) <= 27
    s.set_mission_window(False)
    more = drain_times(s, 4.0)  # the 175 left need 1.4 s at the full rate
    assert len(more) == 200 - len(sent) and more[-1][0] < 3.5


def test_zero_share_pauses_background_and_unaware_mode_ignores_the_window():
    s = Scheduler(1000.0, 100_000, True, background_share=0.0)
    s.enqueue(bytes(100), B)
    s.set_mission_window(True)
    assert s.dequeue(0.0) is None and s.next_departure(0.0) is None
    s.set_mission_window(False)
    assert s.dequeue(0.0) is not None
    u = Scheduler(1000.0, 100_000, False, background_share=0.0)
    u.enqueue(bytes(100), B)
    u.set_mission_window(True)
    assert u.dequeue(0.0) is not None


def test_bad_arguments():
    with pytest.raises(ValueError):
        Scheduler(0, 100, True)
    with pytest.raises(ValueError):
        Scheduler(10, 100, True, background_share=1.5)
    with pytest.raises(ValueError):
        Scheduler(10, 100, True).enqueue(b"x", "bulk")
    assert TrafficClass.of("mission") is M


# -- two pictures and a background flow share one link ----------------------------------------
class MixedSource:
    """Node a: two picture senders and a CBR background flow, all to node b."""

    def __init__(self, net, pictures, kbps):
        self.net = net
        self.senders = [Sender(p) for p in pictures]
        self.cbr = CbrSource("video", kbps)

    def on_message(self, src, payload, now):
        for s in self.senders:
            s.on_message(payload, now)
        return []

    def poll(self, now):
        out = [("b", m, M) for s in self.senders for m in s.poll(now)]
        return out + [("b", p, B) for p in self.cbr.poll(now)]


class MixedSink(InboxNode):
    def __init__(self):
        super().__init__()
        self.sink = CbrSink("video")

    def on_message(self, src, payload, now):
        if payload[:1] == b"\xcb":
            self.sink.on_packet(payload, now, step=int(now))
            return []
        return super().on_message(src, payload, now)


def share_a_link(mission_aware: bool) -> dict:
    pictures = [take_picture("t1", 1, "u1", 48, 1), take_picture("t2", 1, "u1", 48, 2)]
    net = Net(seed=11, rate_kbps=512, mission_aware=mission_aware)
    src, dst = MixedSource(net, pictures, kbps=300), MixedSink()
    net.add("a", src)
    net.add("b", dst)
    net.connect("a", "b")
    net.sched["a"].set_mission_window(True)  # the plan moves pictures across a now
    net.run(60, stop=lambda: len(dst.stored_at) == 2)
    t_pictures = net.now
    bg_during = dst.sink.bytes
    net.sched["a"].set_mission_window(False)
    net.run(t_pictures + 10)
    return {
        "seconds": t_pictures,
        "each": sorted(dst.stored_at.values()),
        "background_share": bg_during * 8 / 1000 / t_pictures / 512,
        "picture_share": sum(p.size for p in pictures) * 8 / 1000 / t_pictures / 512,
        "background_total": dst.sink.bytes,
        "background_offered": src.cbr.sent_bytes,
    }


def test_two_pictures_and_a_background_flow_share_a_link_fairly_in_fifo_mode():
    r = share_a_link(False)
    # Every flow is served in arrival order: background keeps most of its offered 300 of
    # 512 kbit/s (58 %; less the frames still queued), the pictures get the rest and split
    # it evenly between them (they finish close together).
    assert 0.3 <= r["background_share"] <= 0.6
    assert 0.3 <= r["picture_share"] <= 0.6
    first, second = r["each"]
    assert second - first < 0.25 * second
    assert r["seconds"] > 2.5  # 96 kB alone would take 1.6 s


def test_by_priority_in_mission_aware_mode():
    fifo, aware = share_a_link(False), share_a_link(True)
    assert aware["picture_share"] >= 0.85  # the pictures have the link
    # Background is below the pictures and, in the window, throttled to its 10 % share.
    assert aware["background_share"] <= 0.11
    first, second = aware["each"]
    assert second - first < 0.25 * second
    assert aware["seconds"] <= 0.6 * fifo["seconds"]
    # ... and background is delayed, not starved: it flows again when the window closes.
    assert aware["background_total"] >= 0.9 * aware["background_offered"] - 60_000
