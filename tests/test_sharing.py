"""Store-and-forward sharing between nodes in contact, over the simulated network."""

import pytest
from test_transfer_sim import Net, SharingNode

from testbed.emu.eventlog import EVENTS
from testbed.model.camera import take_picture
from testbed.net import transfer as T
from testbed.net.sharing import PeerInfo, Sharing


@pytest.fixture(scope="module")
def pics():
    return [take_picture(f"t{i}", i, "u1", 20, seed=i) for i in range(1, 4)]


def build(net: Net, names, home="base", **options):
    nodes = {n: SharingNode(net, n, home, **options) for n in names}
    for n, node in nodes.items():
        net.add(n, node)
    return nodes


def names_of(events, event):
    return [e for e in events if e.event == event]


def test_a_picture_crosses_three_hops_to_home_with_loss_and_everyone_logs_it(pics):
    net = Net(seed=1, loss=0.10)
    nodes = build(net, ["base", "r1", "r2", "u1"])
    net.chain("base", "r1", "r2", "u1")
    nodes["u1"].sharing.add_picture(pics[0], 0.0)
    home = nodes["base"].sharing
    net.run(30, stop=lambda: pics[0].sha256 in home.received)
    net.run(net.now + 5)  # u1 hears DONE (or home's inventory) across the lossy hops
    rec = home.received[pics[0].sha256]
    assert rec.picture == pics[0] and rec.peer == "u1"  # straight to home, nearest first
    ev = nodes["base"].events
    (received,) = names_of(ev, "picture_received")
    assert received.fields["target"] == "t1" and received.fields["taken_step"] == 1
    assert names_of(ev, "picture_stored")[0].fields["peer"] == "u1"
    sent = names_of(nodes["u1"].events, "chunk_sent")
    assert sent[0].fields["peer"] == "base"
    assert any(e.fields["retransmit"] for e in sent) and not all(e.fields["retransmit"] for e in sent)
    for node in nodes.values():
        assert all(e.event in EVENTS for e in node.events)
    u1 = nodes["u1"].sharing
    fig = u1.figures()
    assert fig["chunks_retransmitted"] > 0 and not u1._senders and T.pid_of(pics[0].sha256) in u1._delivered
    # Counted as sent once its DONE or the last ACK came back; with both lost, home's list
    # retired the transfer instead (this seed's loss pattern), which is not counted.
    assert fig["pictures_sent"] <= 1 and (fig["pictures_sent"] == 1) == (fig["seconds_per_picture"] is not None)


def test_home_first_then_nobody_else_needs_it(pics):
    net = Net(seed=2)
    nodes = build(net, ["base", "r1", "u1"])
    # u1 reaches r1 directly (1 hop) and home through r1 (2 hops): home goes first.
    net.chain("base", "r1", "u1")
    for p in pics:
        nodes["u1"].sharing.add_picture(p, 0.0)
    home = nodes["base"].sharing
    net.run(30, stop=lambda: len(home.received) == 3)
    net.run(net.now + 5)
    assert {s for s in home.received} == {p.sha256 for p in pics}
    # Oldest first: t1, t2, t3 in order of arrival at home.
    order = sorted(home.received.values(), key=lambda r: r.t)
    assert [r.picture.target for r in order] == ["t1", "t2", "t3"]
    # r1 never got a copy: once home holds a picture, no one else is sent it.
    assert nodes["r1"].sharing.store == {}
    assert names_of(nodes["u1"].events, "chunk_sent")[0].fields["peer"] == "base"


def test_data_mule_relay_stores_and_forwards(pics):
    net = Net(seed=3)
    nodes = build(net, ["base", "r1", "u1"])
    net.connect("u1", "r1")  # phase 1: home out of reach; u1 meets r1
    nodes["u1"].sharing.add_picture(pics[1], 0.0)
    net.run(20, stop=lambda: pics[1].sha256 in nodes["r1"].sharing.store)
    assert pics[1].sha256 in nodes["r1"].sharing.store
    assert pics[1].sha256 not in nodes["base"].sharing.received
    net.cut("u1", "r1")  # phase 2: u1 gone, r1 can reach home
    net.connect("r1", "base")
    home = nodes["base"].sharing
    net.run(net.now + 20, stop=lambda: pics[1].sha256 in home.received)
    assert home.received[pics[1].sha256].peer == "r1"
    assert home.received[pics[1].sha256].picture == pics[1]


def test_a_cut_transfer_resumes_from_another_peer(pics):
    big = take_picture("t9", 5, "u1", 100, seed=9)
    net = Net(seed=4)
    nodes = build(net, ["base", "r1", "u1"])
    net.connect("u1", "r1")
    nodes["u1"].sharing.add_picture(big, 0.0)
    net.run(20, stop=lambda: big.sha256 in nodes["r1"].sharing.store)  # r1 holds a copy
    net.connect("u1", "base")
    home = nodes["base"].sharing
    # u1 is nearer home (1 hop) than r1 is (r1 reaches home only through u1): u1 sends.
    net.run(net.now + 20, stop=lambda: home.inbox.held_chunks(big.sha256) >= 40)
    # r1 left it to u1, which is nearer home: no doubled load on u1's radio.
    assert nodes["r1"].sharing.stats.chunks_sent == 0
    net.cut("u1", "base")
    net.cut("u1", "r1")
    net.connect("r1", "base")
    held = home.inbox.held_chunks(big.sha256)
    n = -(-big.size // T.CHUNK_SIZE)
    assert 40 <= held < n
    net.run(net.now + 20, stop=lambda: big.sha256 in home.received)
    assert home.received[big.sha256].picture == big and home.received[big.sha256].peer == "r1"
    # r1 sent only what home was missing (plus the optimistic first few).
    assert nodes["r1"].sharing.stats.chunks_sent <= n - held + 4


def test_a_paused_transfer_resumes_when_contact_returns(pics):
    big = take_picture("t8", 2, "u1", 100, seed=8)
    net = Net(seed=5)
    nodes = build(net, ["base", "u1"])
    net.connect("u1", "base")
    nodes["u1"].sharing.add_picture(big, 0.0)
    home = nodes["base"].sharing
    net.run(20, stop=lambda: home.inbox.held_chunks(big.sha256) >= 30)
    net.cut("u1", "base")
    net.run(net.now + 10)  # out of contact: u1 sends nothing to base meanwhile
    held = home.inbox.held_chunks(big.sha256)
    net.connect("u1", "base")
    before = nodes["u1"].sharing.stats.chunks_sent
    net.run(net.now + 20, stop=lambda: big.sha256 in home.received)
    assert big.sha256 in home.received
    assert nodes["u1"].sharing.stats.chunks_sent - before <= 79 - held + 4


def test_corrupted_pictures_are_rejected_and_logged_and_never_stored():
    pic = take_picture("t1", 1, "u1", 10, seed=1)
    state = {"n": 0}

    def forge(src, dst, payload):
        if payload[1] & 0x0F == T.CHUNK and state["n"] < 1:
            state["n"] += 1
            bad = bytearray(payload)
            bad[30] ^= 0xFF
            bad[-4:] = T._U32.pack(T.zlib.crc32(bytes(bad[:-4])))
            return bytes(bad)
        return payload

    net = Net(seed=6)
    net.tamper = forge
    nodes = build(net, ["base", "u1"])
    net.connect("u1", "base")
    nodes["u1"].sharing.add_picture(pic, 0.0)
    home = nodes["base"].sharing
    net.run(20, stop=lambda: pic.sha256 in home.received)
    net.run(net.now + 1)  # u1 hears DONE
    (rejected,) = names_of(nodes["base"].events, "picture_rejected")
    assert rejected.fields == {"target": "t1", "peer": "u1", "sha256": pic.sha256}
    assert home.received[pic.sha256].picture == pic and all(p.verify() for p in home.store.values())
    assert nodes["u1"].sharing.figures()["restarts"] == 1


def test_inventories_are_exchanged_on_contact_and_home_publishes_its_list(pics):
    a, home = Sharing("u1"), Sharing("base", home=True)
    a.add_picture(pics[0], 0.0)
    out = a.poll(0.0, {"base": PeerInfo(1, 0)})
    inv = [T.decode(m) for p, m in out if isinstance(T.decode(m), T.Inventory)]
    assert inv == [T.Inventory((T.pid_of(pics[0].sha256),), False, solicit=True)]
    replies = home.on_message("u1", out[0][1], 0.0)
    assert replies == []  # home has not seen u1 in its peers yet
    home_out = home.poll(0.0, {"u1": PeerInfo(1, 1)})
    (home_inv,) = [T.decode(m) for _, m in home_out]
    assert home_inv == T.Inventory((), True, solicit=False)  # it knows u1's already
    # u1 asked for an answer; once in reach, home answers a soliciting inventory at once.
    assert len(home.on_message("u1", out[0][1], 0.2)) == 1
    assert home.poll(0.5, {"u1": PeerInfo(1, 1)}) == []  # not again before the interval
    assert home.poll(2.1, {"u1": PeerInfo(1, 1)}) == []
    assert len(home.poll(2.2, {"u1": PeerInfo(1, 1)})) == 1  # periodic, 2 s after the last


def test_nothing_is_sent_before_the_peer_inventory_is_known(pics):
    a = Sharing("u1")
    a.add_picture(pics[0], 0.0)
    out = a.poll(0.0, {"r1": PeerInfo(1, None)})
    assert [type(T.decode(m)) for _, m in out] == [T.Inventory]
    a.on_message("r1", T.encode(T.Inventory(())), 0.01)
    # No route to home yet and the contact just began: home may be behind r1 (routes to it
    # come a TC round later), so nothing starts towards r1 for route_wait seconds.
    assert a.poll(0.02, {"r1": PeerInfo(1, None)}) == []
    out = a.poll(a.route_wait, {"r1": PeerInfo(1, None)})
    kinds = [type(T.decode(m)) for _, m in out]
    assert kinds[0] is T.Offer and T.Chunk in kinds


def test_a_new_contact_waits_for_the_route_home_rather_than_feed_a_relay(pics):
    a = Sharing("u1")
    a.add_picture(pics[0], 0.0)
    a.poll(0.0, {"r1": PeerInfo(1, None)})
    a.on_message("r1", T.encode(T.Inventory(())), 0.01)
    assert a.poll(0.4, {"r1": PeerInfo(1, None)}) == []
    peers = {"r1": PeerInfo(1, 1), "base": PeerInfo(2, 0)}  # the route to home arrived
    a.poll(0.6, peers)
    a.on_message("base", T.encode(T.Inventory((), home=True)), 0.65)
    out = a.poll(0.7, peers)
    offers = [peer for peer, m in out if isinstance(T.decode(m), T.Offer)]
    assert offers == ["base"]  # straight home, end to end, not to r1 first


def test_home_does_not_forward_and_malformed_messages_are_counted(pics):
    home = Sharing("base", home=True)
    home.add_picture(pics[0], 0.0)
    assert pics[0].sha256 in home.received and home.received[pics[0].sha256].peer == ""
    home.on_message("u1", T.encode(T.Inventory(())), 0.0)
    out = home.poll(0.1, {"u1": PeerInfo(1, 1)})
    assert all(isinstance(T.decode(m), T.Inventory) for _, m in out)
    assert home.on_message("u1", b"\x00garbage", 0.2) == []
    assert home.on_message("u1", T.encode(T.Ack(b"\x00" * 8, 0, 0)), 0.2) == []
    assert home.stats.malformed == 1 and home.stats.unexpected == 1
    with pytest.raises(ValueError):
        home.add_picture(type(pics[0])("t1", 1, "u1", "00" * 32, b"x"), 0.0)


def test_many_pictures_split_the_inventory():
    s = Sharing("r1")
    for i in range(T.MAX_INVENTORY + 5):
        p = take_picture("t1", i, "u1", 4, seed=i)
        s.store[p.sha256] = p
    out = s.poll(0.0, {"base": PeerInfo(1, 0)})
    invs = [T.decode(m) for _, m in out]
    assert len(invs) == 2 and sum(len(i.pids) for i in invs) == T.MAX_INVENTORY + 5


def test_next_wakeup_covers_inventories_and_transfers(pics):
    a = Sharing("u1")
    assert a.next_wakeup() is None
    a.add_picture(pics[0], 0.0)
    a.poll(0.0, {"base": PeerInfo(1, 0)})
    assert a.next_wakeup() == pytest.approx(0.25)  # base not heard yet: retry soon
    a.on_message("base", T.encode(T.Inventory((), True)), 0.01)
    a.poll(0.02, {"base": PeerInfo(1, 0)})  # a transfer starts
    wake = a.next_wakeup()
    assert wake is not None and 0.02 < wake <= 0.25


def test_only_home_may_say_it_is_home() -> None:
    """A peer's inventory flagged "home" would make everyone stop offering what it lists."""
    from testbed.net.transfer import Inventory, encode

    s = Sharing("u1", home_name="base")
    pid = b"\x01" * 8
    s.on_message("r1", encode(Inventory((pid,), home=True)), 0.0)
    assert pid not in s._delivered and s.figures()["home_claims_refused"] == 1
    s.on_message("base", encode(Inventory((pid,), home=True)), 0.0)
    assert pid in s._delivered


def _inventories(out) -> list[str]:
    return [peer for peer, m in out if isinstance(T.decode(m), T.Inventory)]


def test_radios_that_hold_nothing_do_not_refresh_each_other_but_refresh_a_holder(pics):
    r1, r2 = Sharing("r1"), Sharing("r2")
    peers = {"r2": PeerInfo(1, 1), "u1": PeerInfo(1, None)}
    assert sorted(_inventories(r1.poll(0.0, peers))) == ["r2", "u1"]  # every contact begins with one
    r1.on_message("r2", r2.poll(0.0, {"r1": PeerInfo(1, 1)})[0][1], 0.01)
    r1.on_message("u1", T.encode(T.Inventory((T.pid_of(pics[0].sha256),))), 0.01)  # u1 holds a picture
    later = [p for t in (2.0, 2.2, 4.0, 6.0, 8.0) for p in _inventories(r1.poll(t, peers))]
    assert later and set(later) == {"u1"}  # the holder, every interval; never the other empty relay
    # ... and an empty node does not chase a peer it has not heard from
    lonely = Sharing("r3")
    lonely.poll(0.0, {"r4": PeerInfo(1, 1)})
    assert [p for t in (0.3, 0.6, 1.0, 3.0) for p in _inventories(lonely.poll(t, {"r4": PeerInfo(1, 1)}))] == []


def test_a_holder_asks_an_unknown_peer_for_its_inventory_until_it_answers(pics):
    u1 = Sharing("u1")
    u1.add_picture(pics[0], 0.0)
    peers = {"r1": PeerInfo(1, 1)}
    assert _inventories(u1.poll(0.0, peers)) == ["r1"]
    assert _inventories(u1.poll(0.3, peers)) == ["r1"]  # inventory_retry: r1 has not answered
    assert T.decode(u1.poll(0.6, peers)[0][1]).solicit
    u1.on_message("r1", T.encode(T.Inventory(())), 0.61)
    assert _inventories(u1.poll(0.9, peers)) == []  # known now, and r1 holds nothing


def test_with_a_route_home_a_picture_goes_home_and_to_no_teammate(pics):
    # u3 holds the picture too and is nearer home, so it sends it there; u1, with a route
    # home of its own, sends it to nobody (not to its teammate u2, nor to relay r1: their
    # copies would cross the radios of the route home).
    pid = T.pid_of(pics[0].sha256)
    u1 = Sharing("u1")
    u1.add_picture(pics[0], 0.0)
    peers = {"u3": PeerInfo(1, 1), "r1": PeerInfo(1, 1), "u2": PeerInfo(1, 3), "base": PeerInfo(2, 0)}
    u1.poll(0.0, peers)
    u1.on_message("u3", T.encode(T.Inventory((pid,))), 0.01)
    for peer in ("r1", "u2"):
        u1.on_message(peer, T.encode(T.Inventory(())), 0.01)
    u1.on_message("base", T.encode(T.Inventory((), home=True)), 0.01)
    offers = [peer for t in (0.1, 0.5, 1.5, 3.0) for peer, m in u1.poll(t, peers) if isinstance(T.decode(m), T.Offer)]
    assert offers == []
    # out of reach of home, the teammate is served (a data mule)
    alone = Sharing("u1")
    alone.add_picture(pics[0], 0.0)
    alone.poll(0.0, {"u2": PeerInfo(1, None)})
    alone.on_message("u2", T.encode(T.Inventory(())), 0.01)
    sent = [peer for t in (1.0, 1.5) for peer, m in alone.poll(t, {"u2": PeerInfo(1, None)})
            if isinstance(T.decode(m), T.Offer)]
    assert sent and set(sent) == {"u2"}


def test_a_first_picture_waits_for_the_inventories_it_asks_for_before_picking_a_peer(pics):
    # Peers do not refresh a node that holds nothing, so when its first picture comes, it
    # knows none of them: it waits up to inventory_wait for home's answer rather than start
    # the picture towards whoever answered first.
    u1 = Sharing("u1")
    peers = {"r1": PeerInfo(1, 1), "base": PeerInfo(2, 0)}
    u1.poll(0.0, peers)
    u1.add_picture(pics[0], 10.0)
    u1.poll(10.0, peers)
    u1.on_message("r1", T.encode(T.Inventory(())), 10.05)
    assert [m for _, m in u1.poll(10.1, peers) if isinstance(T.decode(m), T.Offer)] == []
    u1.on_message("base", T.encode(T.Inventory((), home=True)), 10.2)
    assert [p for p, m in u1.poll(10.25, peers) if isinstance(T.decode(m), T.Offer)] == ["base"]


def test_with_a_route_home_a_holder_asks_only_home_and_empty_relays_leave_it_alone(pics):
    # It sends pictures nowhere else, so it needs no one else's inventory; and an empty
    # relay's inventory is of no use to a holder that will not store pictures with it.
    u1 = Sharing("u1")
    u1.add_picture(pics[0], 0.0)
    peers = {"r1": PeerInfo(1, 1), "base": PeerInfo(2, 0)}
    assert sorted(_inventories(u1.poll(0.0, peers))) == ["base", "r1"]  # the contact's first
    assert [p for t in (0.3, 0.6, 0.9) for p in _inventories(u1.poll(t, peers))] == ["base"] * 3  # until it answers
    r1 = Sharing("r1")
    r1_peers = {"u1": PeerInfo(1, 2), "base": PeerInfo(1, 0)}
    r1.poll(0.0, r1_peers)
    r1.on_message("u1", T.encode(T.Inventory((T.pid_of(pics[0].sha256),))), 0.01)
    assert [p for t in (2.0, 4.0, 6.0) for p in _inventories(r1.poll(t, r1_peers))] == []
    # u1 loses its route home: now r1 may store u1's pictures, and keeps u1 up to date
    r1_peers = {"u1": PeerInfo(1, None)}
    assert _inventories(r1.poll(8.0, r1_peers)) == ["u1"]


def test_a_teammate_nearer_home_with_its_own_picture_of_the_target_sends_it_and_we_do_not():
    # Two UAVs over t2 each took their own picture of it (two SHA-256). u3, nearer home,
    # once offered its copy to u1, so u1 knows that picture id is t2's; u3's inventory lists
    # it: u1 leaves t2 to u3 rather than send a second copy across the route home.
    mine, theirs = take_picture("t2", 4, "u1", 20, seed=1), take_picture("t2", 4, "u3", 20, seed=2)
    assert mine.sha256 != theirs.sha256
    peers = {"u3": PeerInfo(1, 1), "base": PeerInfo(2, 0)}

    def offers_home(u1: Sharing) -> list[str]:
        u1.on_message("u3", T.encode(T.Inventory((T.pid_of(theirs.sha256),))), 0.01)
        u1.on_message("base", T.encode(T.Inventory((), home=True)), 0.01)
        return [p for t in (0.1, 0.5, 1.5, 3.0) for p, m in u1.poll(t, peers) if isinstance(T.decode(m), T.Offer)]

    told = Sharing("u1")
    told.add_picture(mine, 0.0)
    told.poll(0.0, peers)
    replies = told.on_message("u3", T.encode(T.offer_of(theirs)), 0.005)
    assert [type(T.decode(m)) for _, m in replies] == [T.Done]  # a picture of t2 is here already
    assert offers_home(told) == []
    # not knowing which target u3's picture is of, u1 sends its own
    unaware = Sharing("u1")
    unaware.add_picture(mine, 0.0)
    unaware.poll(0.0, peers)
    assert set(offers_home(unaware)) == {"base"}


def test_homes_done_for_a_picture_of_the_same_target_is_final(pics):
    # Home holds another UAV's picture of t1 and answers our OFFER with DONE: we never offer
    # ours to home again, also once that answer is older than an inventory's hold.
    ours = pics[0]
    peers = {"base": PeerInfo(1, 0)}
    u1 = Sharing("u1")
    u1.add_picture(ours, 0.0)
    u1.poll(0.0, peers)
    u1.on_message("base", T.encode(T.Inventory((), home=True)), 0.01)
    first = [m for _, m in u1.poll(0.1, peers) if isinstance(T.decode(m), T.Offer)]
    assert first
    u1.on_message("base", T.encode(T.Done(ours.sha256)), 0.2)
    later = []
    for t in (1.0, 5.0, 10.0, 20.0, 40.0):
        u1.on_message("base", T.encode(T.Inventory((), home=True)), t - 0.05)  # still not our copy
        later += [T.decode(m) for _, m in u1.poll(t, peers)]
    assert not any(isinstance(m, (T.Offer, T.Chunk)) for m in later)
