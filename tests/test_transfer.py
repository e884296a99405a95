"""Sender and Inbox over a seeded lossy in-process network (see test_transfer_sim)."""

import random

import pytest
from test_transfer_sim import InboxNode, Net, RelayNode, SenderNode

from testbed.model.camera import make_picture, take_picture
from testbed.net import transfer as T


@pytest.fixture(scope="module")
def pic48():
    return take_picture("t1", 2, "u1", 48, seed=0)


def _line(net: Net, sender: SenderNode, receiver: InboxNode, hops: int) -> None:
    names = ["a"] + [f"r{i}" for i in range(hops - 1)] + ["b"]
    net.add("a", sender)
    net.add("b", receiver)
    for n in names[1:-1]:
        net.add(n, RelayNode())
    net.chain(*names)


def _stored_intact(receiver: InboxNode, pic) -> bool:
    got = receiver.inbox.store.get(pic.sha256)
    return got is not None and got.data == pic.data and (got.target, got.taken_step, got.taken_by) == (
        pic.target, pic.taken_step, pic.taken_by)


def test_one_hop_without_loss_sends_every_chunk_once(pic48):
    net = Net(seed=0)
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 1)
    net.run(10, stop=lambda: s.done)
    st = s.senders[0].stats
    assert s.done and _stored_intact(r, pic48)
    assert st.chunks_sent == s.senders[0].n_chunks == -(-pic48.size // T.CHUNK_SIZE) and st.chunks_retransmitted == 0
    assert st.seconds is not None and st.seconds < 0.9  # 48 kB at 512 kbit/s is 0.75 s of air
    assert r.inbox.stats.pictures_stored == 1


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_picture_crosses_three_hops_intact_with_ten_percent_loss(pic48, seed):
    net = Net(seed=seed, loss=0.10)
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 3)
    net.run(30, stop=lambda: s.done)
    assert s.done and _stored_intact(r, pic48)
    assert net.lost > 0 and s.senders[0].stats.chunks_retransmitted > 0  # the loss was real
    assert all(p.verify() for p in r.inbox.store.values())


def test_low_rate_does_not_cause_spurious_retransmissions(pic48):
    # 16 chunks wait in the queue at 64 kbit/s (2.7 s): the adaptive RTO must cover that.
    net = Net(seed=0, rate_kbps=64)
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 2)
    net.run(30, stop=lambda: s.done)
    assert s.done and s.senders[0].stats.chunks_retransmitted == 0


def _flip_chunk_bytes(rate: float, rng: random.Random, fix_crc: bool = False):
    def tamper(src, dst, payload):
        if payload[1] & 0x0F == T.CHUNK and rng.random() < rate:
            bad = bytearray(payload)
            bad[rng.randrange(20, len(bad) - 4)] ^= 0x5A
            if fix_crc:  # an adversary that also fixes the CRC: only the SHA-256 catches it
                bad[-4:] = T._U32.pack(T.zlib.crc32(bytes(bad[:-4])))
            return bytes(bad)
        return payload
    return tamper


def test_corrupted_chunks_are_rejected_and_retransmitted(pic48):
    net = Net(seed=4)
    net.tamper = _flip_chunk_bytes(0.2, random.Random(4))
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 1)
    net.run(30, stop=lambda: s.done)
    assert r.malformed > 0  # the receiver dropped the corrupted ones
    assert s.senders[0].stats.chunks_retransmitted >= r.malformed // 2
    assert s.done and _stored_intact(r, pic48)


def test_truncated_chunks_are_rejected_and_retransmitted(pic48):
    rng = random.Random(5)
    cut = []

    def tamper(src, dst, payload):
        if payload[1] & 0x0F == T.CHUNK and rng.random() < 0.2:
            cut.append(1)
            return payload[: rng.randrange(1, len(payload))]
        return payload

    net = Net(seed=5)
    net.tamper = tamper
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 1)
    net.run(30, stop=lambda: s.done)
    assert len(cut) > 0 and r.malformed == len(cut)
    assert s.done and _stored_intact(r, pic48)


def test_a_corruption_that_passes_the_crc_is_caught_by_sha256_and_the_transfer_restarts(pic48):
    rng = random.Random(6)
    state = {"n": 0}

    def tamper(src, dst, payload):
        # Corrupt exactly one chunk, CRC fixed: it is accepted, the whole picture is not.
        if payload[1] & 0x0F == T.CHUNK and state["n"] == 0 and rng.random() < 0.3:
            state["n"] += 1
            return _flip_chunk_bytes(1.0, rng, fix_crc=True)(src, dst, payload)
        return payload

    net = Net(seed=6)
    net.tamper = tamper
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 1)
    stored_wrong = []
    original = r.inbox._on_chunk

    def watch(chunk, now):
        out = original(chunk, now)
        stored_wrong.extend(p for p in r.inbox.store.values() if not p.verify())
        return out

    r.inbox._on_chunk = watch
    net.run(30, stop=lambda: s.done)
    assert state["n"] == 1
    assert r.inbox.stats.pictures_rejected == 1 and not stored_wrong
    assert s.senders[0].stats.restarts == 1
    assert s.done and _stored_intact(r, pic48)
    assert s.senders[0].stats.chunks_sent >= 2 * s.senders[0].n_chunks - 5  # resent nearly all


def test_transfer_resumes_after_the_link_is_cut_and_restored(pic48):
    net = Net(seed=7)
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 1)
    sender = s.senders[0]
    net.run(10, stop=lambda: r.inbox.held_chunks(pic48.sha256) >= 15)
    net.cut("a", "b")
    net.run(net.now + 0.1)  # frames already in the air still land
    held = r.inbox.held_chunks(pic48.sha256)
    net.run(net.now + 5.0)  # the sender keeps trying into the void, backing off
    assert not s.done and r.inbox.held_chunks(pic48.sha256) == held
    sent_before = sender.stats.chunks_sent
    net.connect("a", "b")
    sender.resume(net.now)  # what sharing does when the peer is reachable again
    net.run(net.now + 20, stop=lambda: s.done)
    assert s.done and _stored_intact(r, pic48)
    after = sender.stats.chunks_sent - sent_before
    # Only what was missing (plus an optimistic few) crossed after the restore.
    assert after <= sender.n_chunks - held + 4
    assert r.inbox.stats.chunks_duplicate <= 6


def test_transfer_resumes_from_another_peer(pic48):
    net = Net(seed=8)
    first, second, r = SenderNode("c", pic48), SenderNode("c", pic48), InboxNode()
    second.active = False
    net.add("a", first)
    net.add("b", second)
    net.add("c", r)
    net.connect("a", "c")
    net.connect("b", "c")
    net.run(10, stop=lambda: r.inbox.held_chunks(pic48.sha256) >= 20)
    net.cut("a", "c")
    first.active = False
    held = r.inbox.held_chunks(pic48.sha256)
    second.active = True
    net.run(net.now + 20, stop=lambda: second.done)
    assert second.done and _stored_intact(r, pic48)
    other = second.senders[0].stats
    assert other.chunks_sent <= second.senders[0].n_chunks - held + 4  # only the missing part
    assert other.chunks_retransmitted == 0


def test_receiver_that_lost_its_state_is_resynchronised(pic48):
    net = Net(seed=9)
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, 1)
    net.run(10, stop=lambda: r.inbox.held_chunks(pic48.sha256) >= 30)
    r.inbox = T.Inbox()  # e.g. the node process restarted: everything it had is gone
    net.run(net.now + 30, stop=lambda: s.done)
    assert s.done and _stored_intact(r, pic48)


def test_two_senders_of_the_same_picture_fill_one_reassembly(pic48):
    net = Net(seed=10)
    a, b, r = SenderNode("c", pic48), SenderNode("c", pic48), InboxNode()
    net.add("a", a)
    net.add("b", b)
    net.add("c", r)
    net.connect("a", "c")
    net.connect("b", "c")
    net.run(20, stop=lambda: a.done and b.done)
    assert a.done and b.done and _stored_intact(r, pic48)
    assert r.inbox.stats.pictures_stored == 1


# -- the state machines directly -----------------------------------------------------------
def small_picture(n_bytes=3000, seed=0):
    rng = random.Random(seed)
    return make_picture("t1", 1, "u1", rng.randbytes(n_bytes))


def test_offer_for_a_stored_picture_is_answered_done():
    pic = small_picture()
    inbox = T.Inbox({pic.sha256: pic})
    (reply,) = inbox.on_message(T.encode(T.offer_of(pic)), 0.0)
    assert T.decode(reply) == T.Done(pic.sha256)


def test_chunks_for_an_unknown_picture_are_ignored():
    pic = small_picture()
    inbox = T.Inbox()
    assert inbox.on_message(T.Chunk(T.pid_of(pic.sha256), 0, pic.data[:100], True), 0.0) == []
    assert inbox.stats.chunks_unknown == 1


def test_chunks_that_do_not_fit_the_offer_are_bad():
    pic = small_picture()
    inbox = T.Inbox()
    inbox.on_message(T.offer_of(pic, 1000), 0.0)
    pid = T.pid_of(pic.sha256)
    assert [T.decode(m) for m in inbox.on_message(T.Chunk(pid, 0, pic.data[:999], True), 0.0)] == [T.Ack(pid, 0, 0, (), (0, 0))]
    inbox.on_message(T.Chunk(pid, 3, pic.data[:1000], True), 0.0)  # there are only 3 chunks
    assert inbox.stats.chunks_bad == 2 and inbox.held_chunks(pic.sha256) == 0


def test_an_offer_with_another_geometry_starts_a_new_epoch():
    pic = small_picture()
    inbox = T.Inbox()
    inbox.on_message(T.offer_of(pic, 1000), 0.0)
    inbox.on_message(T.Chunk(T.pid_of(pic.sha256), 0, pic.data[:1000]), 0.0)
    (reply,) = inbox.on_message(T.offer_of(pic, 500), 1.0)
    ack = T.decode(reply)
    assert ack.epoch == 1 and ack.cum == 0 and inbox.held_chunks(pic.sha256) == 0


def _exchange(sender: T.Sender, inbox: T.Inbox, now: float, drop=lambda m: False) -> None:
    for msg in sender.poll(now):
        if drop(msg):
            continue
        for reply in inbox.on_message(msg, now):
            sender.on_message(reply, now)


def test_sender_ignores_other_pictures_and_stale_epochs():
    pic, other = small_picture(seed=1), small_picture(seed=2)
    s = T.Sender(pic, chunk_size=500)
    s.poll(0.0)
    s.on_message(T.Done(other.sha256), 0.1)
    s.on_message(T.Ack(T.pid_of(other.sha256), 0, 6), 0.1)
    assert not s.done and s.acked_chunks == 0
    s.on_message(T.Ack(s.pid, 5, 2), 0.2)
    assert s.epoch == 5 and s.acked_chunks == 2
    s.on_message(T.Ack(s.pid, 4, 6), 0.3)  # from before a restart: ignored
    assert s.acked_chunks == 2
    s.on_message(T.Ack(s.pid, 6, 0), 0.4)  # the receiver restarted: start over
    assert s.stats.restarts == 1 and s.acked_chunks == 0


def test_done_ends_the_sender_and_polls_return_nothing():
    pic = small_picture()
    s, inbox = T.Sender(pic, chunk_size=500), T.Inbox()
    t = 0.0
    while not s.done and t < 5:
        _exchange(s, inbox, t)
        t += 0.01
    assert s.done and s.poll(t + 100) == [] and s.next_wakeup() is None
    assert s.stats.chunks_sent == 6 and s.stats.finished_at is not None


def test_a_lost_done_is_recovered():
    pic = small_picture()
    s, inbox = T.Sender(pic, chunk_size=500), T.Inbox()
    drop_done = {"n": 0}
    t = 0.0
    while not s.done and t < 10:
        for msg in s.poll(t):
            for reply in inbox.on_message(msg, t):
                if isinstance(T.decode(reply), T.Done) and drop_done["n"] < 2:
                    drop_done["n"] += 1
                    continue
                s.on_message(reply, t)
        t += 0.01
    # The retransmitted chunk (tail probe, then RTO) is answered with DONE again.
    assert s.done and drop_done["n"] == 2


def test_lost_last_chunk_is_recovered_without_waiting_for_the_rto():
    pic = small_picture(6000)
    s, inbox = T.Sender(pic, chunk_size=500, rto_initial=5.0, rto_min=5.0), T.Inbox()
    last = pic.size // 500 - 1 if pic.size % 500 == 0 else pic.size // 500
    dropped = []

    def drop(msg):
        m = T.decode(msg)
        if isinstance(m, T.Chunk) and m.index == last and not dropped:
            dropped.append(m)
            return True
        return False

    t = 0.0
    while not s.done and t < 20:
        _exchange(s, inbox, t, drop)
        t += 0.005
    assert dropped and s.done and t < 1.0  # tail loss probe, not the 5 s RTO
    assert s.stats.probes == 1 and s.stats.timeouts == 0


def test_sender_rejects_bad_options():
    pic = small_picture()
    for bad in ({"chunk_size": 5}, {"chunk_size": T.CHUNK_SIZE + 1}, {"window": 0}, {"ack_every": 0}):
        with pytest.raises(ValueError):
            T.Sender(pic, **bad)


@pytest.mark.parametrize("hops, rate", [(4, 32), (6, 32), (6, 64)])
def test_a_timeout_on_a_slow_long_route_resends_one_chunk_not_the_window(pic48, hops, rate):
    # Before the first RTT sample the RTO (1 s) is shorter than the first ACK takes here;
    # the chunks behind the oldest are still on their way, so only the oldest is sent again.
    net = Net(seed=0, rate_kbps=rate)
    s, r = SenderNode("b", pic48), InboxNode()
    _line(net, s, r, hops)
    net.run(60, stop=lambda: s.done)
    st = s.senders[0].stats
    assert s.done and _stored_intact(r, pic48) and net.lost == 0
    assert st.timeouts >= 1  # the case this is about
    assert st.chunks_retransmitted == st.timeouts and st.fast_retransmits == 0


def test_an_offer_of_a_target_already_held_is_answered_done_after_the_optimistic_start(pic48):
    # A second UAV over a target takes a picture of its own (another sha256); the mission
    # needs one per target, so a node holding one declines the other at its OFFER.
    net = Net(seed=0)
    s, r = SenderNode("b", take_picture("t1", 7, "u2", 48, seed=0)), InboxNode()
    assert s.senders[0].picture.sha256 != pic48.sha256
    r.inbox.store[pic48.sha256] = pic48
    _line(net, s, r, 1)
    net.run(5, stop=lambda: s.done)
    sender = s.senders[0]
    assert s.done and sender.stats.chunks_sent <= sender.start_burst < sender.n_chunks  # only the optimistic start
    assert list(r.inbox.store) == [pic48.sha256] and r.inbox.stats.chunks_received == 0
