"""CBR background flows: the source keeps its rate in emulated time; the sink counts."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.net.traffic import CbrSink, CbrSource, PacketError, decode_packet, encode_packet


def run_source(src: CbrSource, until: float, dt: float) -> list[bytes]:
    out, t = [], 0.0
    while t <= until + 1e-9:
        out += src.poll(t)
        t = round(t + dt, 9)
    return out


@pytest.mark.parametrize("dt", [0.001, 0.037, 0.25])
def test_source_rate_is_exact_whatever_the_polling(dt):
    src = CbrSource("video", 100.0, packet_bytes=1000)  # 12.5 packets per second
    pkts = run_source(src, 10.0, dt)
    assert len(pkts) in (125, 126)  # packet 0 at t=0, then every 0.08 s
    assert all(len(p) == 1000 for p in pkts)
    assert [decode_packet(p).seq for p in pkts] == list(range(len(pkts)))
    assert src.sent_bytes == 1000 * len(pkts) and src.skipped == 0


def test_inactive_source_sends_nothing_and_restarts_without_a_burst():
    src = CbrSource("video", 80.0, packet_bytes=1000, active=False)  # one per 0.1 s
    assert src.poll(5.0) == [] and src.next_departure() is None
    src.set_active(True, 5.0)
    assert len(src.poll(5.0)) == 1 and len(src.poll(5.35)) == 3
    src.set_active(False, 5.4)
    assert src.poll(9.0) == []
    src.set_active(True, 9.0)
    assert len(src.poll(9.0)) == 1  # not the 36 it would have sent while stopped


def test_a_long_gap_in_polling_skips_packets_instead_of_bursting():
    src = CbrSource("video", 80.0, packet_bytes=1000, max_lag=0.5)
    src.poll(0.0)
    burst = src.poll(10.0)
    assert len(burst) <= 7 and src.skipped >= 93
    assert decode_packet(burst[-1]).seq == 100  # numbering continues: the sink sees the gap


def test_sink_counts_bytes_loss_duplicates_and_goodput_per_step():
    sink = CbrSink("video")
    pkts = [encode_packet("video", i, i * 0.1, 500) for i in range(10)]
    for i, p in enumerate(pkts):
        if i in (3, 7):
            continue  # lost
        assert sink.on_packet(p, i * 0.1 + 0.02, step=i // 5)
    assert not sink.on_packet(pkts[0], 2.0, step=1)  # duplicate
    assert not sink.on_packet(encode_packet("other", 50, 0.0, 500), 2.0)
    assert not sink.on_packet(b"\x00\x01", 2.0)
    assert (sink.packets, sink.bytes, sink.lost, sink.duplicates, sink.malformed) == (8, 4000, 2, 1, 2)
    assert sink.loss == pytest.approx(0.2)
    assert sink.mean_delay == pytest.approx(0.02)
    assert sink.goodput_kbps(0, 5.0) == pytest.approx(4 * 500 * 8 / 1000 / 5.0)
    assert sink.goodput_kbps(9, 5.0) == 0.0
    assert sink.figures()["lost"] == 2


def test_bad_arguments():
    with pytest.raises(ValueError):
        CbrSource("video", 0)
    with pytest.raises(ValueError):
        CbrSource("video", 10, packet_bytes=5)
    with pytest.raises(ValueError):
        CbrSource("video", 10, packet_bytes=5000)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=1400))
def test_decode_packet_only_raises_packet_error(data):
    try:
        pkt = decode_packet(data)
    except PacketError:
        return
    assert pkt.size == len(data)


def test_packet_round_trip():
    p = decode_packet(encode_packet("cam-2", 7, 1.25, 300))
    assert (p.flow, p.seq, p.sent_at, p.size) == ("cam-2", 7, 1.25, 300)
