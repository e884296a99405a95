"""Pure tests of the OLSR-style state machine: a discrete-time simulation of many nodes."""

from __future__ import annotations

import math

import networkx as nx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from testbed.net.routing import Codec, OlsrState, next_hops, select_mprs, seq_newer

HELLO, TC, HOLD = 0.2, 0.4, 3
DT = 0.05  # one tick; HELLO every 4 ticks, TC every 8, each node with its own phase


class Sim:
    """Delivers HELLO and TC between OlsrState objects along the edges of a true graph."""

    def __init__(self, graph: nx.Graph, use_ids: bool = False, tc: float = TC) -> None:
        self.graph = graph
        self.names = sorted(graph)
        ids = {n: i for i, n in enumerate(self.names)} if use_ids else None
        self.ids = ids
        self.tc = tc
        self.states = {n: OlsrState(n, HELLO, tc, HOLD, ids=ids) for n in self.names}
        self.alive = set(self.names)
        self.tick = 0
        self.last_sent: dict[str, float] = {}  # any frame
        self.last_hello: dict[str, float] = {}

    @property
    def now(self) -> float:
        return round(self.tick * DT, 9)

    def neighbours(self, n: str) -> list[str]:
        return [m for m in self.graph[n] if m in self.alive]

    def step(self) -> None:
        now = self.now
        for i, n in enumerate(self.names):
            if n not in self.alive:
                continue
            if (self.tick + i) % round(HELLO / DT) == 0:
                payload = self.states[n].make_hello(now, (float(i), 0.0))
                self.last_sent[n] = self.last_hello[n] = now
                for m in self.neighbours(n):
                    self.states[m].on_hello(n, payload, now)
            if (self.tick + i) % round(self.tc / DT) == 0:
                tc = self.states[n].make_tc(now)
                if tc is not None:
                    self.last_sent[n] = now
                    self.flood(n, tc, now)
        self.tick += 1

    def flood(self, origin: str, tc: bytes, now: float) -> None:
        queue = [(origin, m) for m in self.neighbours(origin)]
        while queue:
            sender, receiver = queue.pop(0)
            if self.states[receiver].on_tc(sender, tc, now):
                queue.extend((receiver, m) for m in self.neighbours(receiver))

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            self.step()

    def kill(self, n: str) -> None:
        self.alive.discard(n)


def expected_routes(graph: nx.Graph, me: str) -> dict[str, str]:
    """Shortest-path next hops on the true graph, computed independently; ties to the smallest name."""
    dist = nx.single_source_shortest_path_length(graph, me)
    out = {}
    for dest, d in dist.items():
        if dest == me:
            continue
        to_dest = nx.single_source_shortest_path_length(graph, dest)
        out[dest] = min(n for n in graph[me] if to_dest.get(n) == d - 1)
    return out


@st.composite
def connected_graphs(draw, min_nodes: int = 2, max_nodes: int = 12) -> nx.Graph:
    n = draw(st.integers(min_nodes, max_nodes))
    g = nx.Graph()
    names = [f"n{i}" for i in range(n)]
    g.add_nodes_from(names)
    for i in range(1, n):  # a random spanning tree keeps it connected
        g.add_edge(names[i], names[draw(st.integers(0, i - 1))])
    extra = draw(st.lists(st.tuples(st.integers(0, n - 1), st.integers(0, n - 1)), max_size=2 * n))
    g.add_edges_from((names[a], names[b]) for a, b in extra if a != b)
    return g


CONVERGE = 3.0  # emulated seconds; enough for any graph of <= 12 nodes with these intervals


def test_three_node_chain_routes_through_the_middle() -> None:
    sim = Sim(nx.path_graph(["a", "b", "c"]))
    sim.run(CONVERGE)
    now = sim.now
    assert sim.states["a"].routes(now) == {"b": "b", "c": "b"}
    assert sim.states["c"].routes(now) == {"b": "b", "a": "b"}
    assert sim.states["b"].routes(now) == {"a": "a", "c": "c"}
    assert sim.states["a"].mprs(now) == {"b"} and sim.states["b"].mpr_selectors(now) == {"a", "c"}
    assert sim.states["a"].neighbours(now) == ["b"]
    assert sim.states["a"].heard_positions(now) == {"b": (1.0, 0.0)}
    events = [c.event for c in sim.states["a"].pop_changes(now)]
    assert events.count("link_up") == 1 and "route_change" in events and "mpr" in events
    assert sim.states["a"].pop_changes(now) == []


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(graph=connected_graphs(), use_ids=st.booleans())
def test_converged_routes_are_true_shortest_paths_and_mprs_cover(graph: nx.Graph, use_ids: bool) -> None:
    sim = Sim(graph, use_ids)
    sim.run(CONVERGE)
    now = sim.now
    for me in graph:
        state = sim.states[me]
        assert state.routes(now) == expected_routes(graph, me), me
        assert state.hop_counts(now) == {n: d for n, d in nx.single_source_shortest_path_length(graph, me).items()
                                         if n != me}
        true_two_hop = {x for x, d in nx.single_source_shortest_path_length(graph, me, cutoff=2).items() if d == 2}
        assert state.two_hop(now) == true_two_hop
        mprs = state.mprs(now)
        covered = set().union(*(set(graph[m]) for m in mprs)) if mprs else set()
        assert true_two_hop <= covered, (me, mprs)
        assert mprs <= set(graph[me])
        for other in graph[me]:  # the MPR selector set mirrors the neighbours' MPR sets
            assert (other in state.mpr_selectors(now)) == (me in sim.states[other].mprs(now))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(graph=connected_graphs(min_nodes=3), data=st.data())
def test_routes_through_a_dead_node_vanish_within_the_hold_time_not_before(graph: nx.Graph, data) -> None:
    sim = Sim(graph)
    sim.run(CONVERGE)
    victim = data.draw(st.sampled_from(sorted(graph)))
    others = [n for n in graph if n != victim]
    sim.kill(victim)
    last, last_hello = sim.last_sent[victim], sim.last_hello[victim]
    state0 = sim.states[others[0]]
    hold_hello, bound = state0.hold_hello, state0.route_hold
    # not at once: up to the neighbours' hold time after its last frame, every node still routes to it
    while sim.now < last_hello + hold_hello - DT - 1e-9:
        sim.step()
        for n in others:
            assert victim in sim.states[n].routes(sim.now), (n, sim.now)
    # within the hold time: the routes equal those of the graph without it
    while sim.now <= last + bound + 1e-9:
        sim.step()
    rest = graph.subgraph(others)
    for n in others:
        assert sim.states[n].routes(sim.now) == expected_routes(rest, n), n
        assert victim not in sim.states[n].heard_positions(sim.now)
    events = [c for n in others for c in sim.states[n].pop_changes(sim.now)]
    downs = {c.t for c in events if c.event == "link_down" and c.fields["neighbour"] == victim}
    assert downs and all(last_hello + hold_hello - 1e-9 <= t <= last_hello + hold_hello + HELLO for t in downs)


def test_a_silent_radio_leaves_the_table_when_its_neighbours_withdraw_it_not_when_its_tc_expires() -> None:
    # TCs five times rarer than HELLOs: the victim (an MPR, so it originates TCs) has its
    # last TC held 3 s; its neighbours notice its silence after 0.6 s and withdraw it in
    # their next TCs. Only what a radio still reachable says counts, so the victim's own TC
    # cannot keep its links alive.
    graph = nx.path_graph(["a", "b", "c", "d", "e"])
    sim = Sim(graph, tc=1.0)
    sim.run(3 * CONVERGE)
    assert "c" in sim.states["a"].routes(sim.now) and "c" in sim.states["b"].mprs(sim.now)
    sim.kill("c")
    last, hold_tc = sim.last_sent["c"], sim.states["a"].hold_tc
    while sim.now <= sim.last_hello["c"] + sim.states["a"].hold_hello + HELLO + sim.tc + DT:
        sim.step()
    assert sim.now < last + hold_tc  # the victim's last TC is still held everywhere
    rest = graph.subgraph(["a", "b", "d", "e"])  # two halves now
    for n in rest:
        assert sim.states[n].routes(sim.now) == expected_routes(rest, n), n
        assert "c" not in sim.states[n].hop_counts(sim.now)


def test_a_recovered_node_is_routed_again() -> None:
    graph = nx.path_graph(["a", "b", "c", "d"])
    sim = Sim(graph)
    sim.run(CONVERGE)
    sim.kill("c")
    sim.run(2 * sim.states["a"].route_hold)
    assert sim.states["a"].routes(sim.now) == {"b": "b"}
    sim.states["c"] = OlsrState("c", HELLO, TC, HOLD)  # a restarted node: sequence numbers from 0
    sim.alive.add("c")
    sim.run(CONVERGE)
    assert sim.states["a"].routes(sim.now) == {"b": "b", "c": "b", "d": "b"}


def test_an_asymmetric_link_is_not_used() -> None:
    a, b = OlsrState("a"), OlsrState("b")
    for k in range(10):  # b hears a, a never hears b
        b.on_hello("a", a.make_hello(k * 0.2), k * 0.2)
    assert b.heard(2.0) == ["a"] and b.neighbours(2.0) == [] and b.routes(2.0) == {}
    assert b.heard_positions(2.0) == {}  # a sent no position


def test_a_hello_that_no_longer_lists_us_ends_the_link_at_once() -> None:
    a, b = OlsrState("a"), OlsrState("b")
    for k in range(3):
        t = k * 0.2
        b.on_hello("a", a.make_hello(t), t)
        a.on_hello("b", b.make_hello(t), t)
    assert a.neighbours(0.5) == ["b"]
    a.on_hello("b", OlsrState("b").make_hello(0.6), 0.6)  # b restarted and has not heard a yet
    assert a.neighbours(0.6) == [] and a.heard(0.6) == ["b"]


def test_tc_from_a_non_neighbour_is_ignored_and_own_tc_not_relayed() -> None:
    a = OlsrState("a")
    other = OlsrState("x")
    other.on_hello("y", OlsrState("y").make_hello(0.0), 0.0)
    other.on_hello("y", b"\x01\x00\x00\x01\x01x\x02", 0.1)  # y lists x as symmetric
    tc = other.make_tc(0.2)
    assert tc is not None
    assert a.on_tc("x", tc, 0.2) is False and a.routes(0.2) == {}
    assert other.on_tc("y", tc, 0.3) is False


def test_duplicate_tc_is_relayed_once() -> None:
    sim = Sim(nx.path_graph(["a", "b", "c", "d"]))
    sim.run(CONVERGE)
    tc = sim.states["b"].make_tc(sim.now)
    assert tc is not None
    assert sim.states["c"].on_tc("b", tc, sim.now) is True
    assert sim.states["c"].on_tc("b", tc, sim.now) is False
    assert sim.states["d"].on_tc("c", tc, sim.now) is False  # d is nobody's MPR


def test_only_nodes_selected_as_mpr_originate_tcs_once_the_topology_is_quiet() -> None:
    sim = Sim(nx.path_graph(["a", "b", "c", "d"]))
    sim.run(CONVERGE)
    now = sim.now
    assert {n for n in "abcd" if sim.states[n].mpr_selectors(now)} == {"b", "c"}
    assert sim.states["a"].make_tc(now) is None and sim.states["d"].make_tc(now) is None
    assert sim.states["b"].make_tc(now) is not None and sim.states["c"].make_tc(now) is not None
    # the ends are still known everywhere: b and c advertise their links
    assert sim.states["a"].routes(now) == {"b": "b", "c": "b", "d": "b"}
    assert sim.states["d"].routes(now) == {"c": "c", "b": "c", "a": "c"}


def test_an_unselected_node_keeps_sending_tcs_for_a_hold_time_after_its_links_change() -> None:
    sim = Sim(nx.path_graph(["a", "b", "c"]))
    sim.run(CONVERGE)
    a = sim.states["a"]
    assert a.make_tc(sim.now) is None
    sim.graph.add_edge("a", "c")  # a new neighbour: a's previous TC (if any) is out of date
    while "c" not in a.neighbours(sim.now):
        sim.step()
    changed = sim.now
    sent = []
    while sim.now < changed + a.hold_tc + 2 * TC:
        sent.append((sim.now, a.make_tc(sim.now) is not None))
        sim.step()
    assert a.mpr_selectors(sim.now) == frozenset()  # a triangle: nobody needs a
    assert all(ok for t, ok in sent if t < changed + a.hold_tc - 1e-9)
    assert not any(ok for t, ok in sent if t >= changed + a.hold_tc + 1e-9)


def test_route_cache_is_reused_until_the_table_changes() -> None:
    sim = Sim(nx.path_graph(["a", "b", "c"]))
    sim.run(CONVERGE)
    state = sim.states["a"]
    state.routes(sim.now)
    version = state._routes_version
    sim.run(1.0)  # only refreshes
    state.routes(sim.now)
    assert state._routes_version == version


def test_hundred_neighbours_fit_in_a_frame() -> None:
    names = ["home"] + [f"relay{i:03d}" for i in range(100)]
    ids = {n: i for i, n in enumerate(names)}
    me = OlsrState("home", ids=ids)
    for t, n in enumerate(names[1:]):
        peer = OlsrState(n, ids=ids)
        me.on_hello(n, peer.make_hello(0.0, (3.0, 4.0)), 0.0)
        peer.on_hello("home", me.make_hello(0.0), 0.0)
        me.on_hello(n, peer.make_hello(0.0, (3.0, 4.0)), 0.0)
    hello, tc = me.make_hello(0.1, (1.5, 2.5)), me.make_tc(0.1)
    assert len(me.neighbours(0.1)) == 100
    assert len(hello) <= 320 and tc is not None and len(tc) <= 220
    assert len(hello) + 19 + 16 <= 1400
    names_only = Codec()
    with pytest.raises(ValueError):  # without ids, a big set is refused rather than cut
        names_only.encode_tc("x" * 32, 1, 1, {f"{'y' * 30}{i:02d}" for i in range(60)})


@given(pos=st.none() | st.tuples(st.floats(-1e6, 1e6, width=32), st.floats(-1e6, 1e6, width=32)),
       links=st.dictionaries(st.sampled_from([f"n{i}" for i in range(30)]), st.sampled_from([1, 2, 3])),
       use_ids=st.booleans())
def test_hello_round_trip(pos, links, use_ids) -> None:
    codec = Codec({f"n{i}": i for i in range(30)} if use_ids else None)
    hello = codec.decode_hello(codec.encode_hello(pos, links))
    assert hello.links == links and hello.pos == pos


@given(adv=st.frozensets(st.sampled_from([f"n{i}" for i in range(30)])), seq=st.integers(0, 65535),
       ansn=st.integers(0, 65535), use_ids=st.booleans())
def test_tc_round_trip(adv, seq, ansn, use_ids) -> None:
    codec = Codec({f"n{i}": i for i in range(30)} if use_ids else None)
    tc = codec.decode_tc(codec.encode_tc("n3", seq, ansn, adv))
    assert (tc.origin, tc.msg_seq, tc.ansn, tc.advertised) == ("n3", seq, ansn, adv)


def _valid_payloads() -> list[bytes]:
    ids = {f"n{i}": i for i in range(5)}
    out = []
    for codec in (Codec(ids), Codec()):
        out.append(codec.encode_hello((1.0, 2.0), {"n1": 1, "n2": 3}))
        out.append(codec.encode_tc("n1", 5, 7, frozenset({"n2", "n3"})))
    return out


@settings(max_examples=400)
@given(data=st.binary(max_size=1600) | st.sampled_from(_valid_payloads()).flatmap(
    lambda p: st.tuples(st.integers(0, len(p)), st.binary(max_size=8), st.integers(0, len(p) - 1),
                        st.integers(0, 255)).map(lambda m: (p[: m[0]] + m[1] + p[m[0]:])[: m[2]] +
                                                bytes([m[3]]) + p[m[2] + 1:])),
       use_ids=st.booleans())
def test_garbage_raises_only_value_error(data: bytes, use_ids: bool) -> None:
    ids = {f"n{i}": i for i in range(5)}
    state = OlsrState("n0", ids=ids if use_ids else None)
    state.on_hello("n1", state.codec.encode_hello(None, {"n0": 2}), 0.0)
    before = state.routes(0.0)
    for call in (lambda: state.on_hello("n1", data, 0.1), lambda: state.on_tc("n1", data, 0.1)):
        try:
            call()
        except ValueError:
            pass
    for decode in (state.codec.decode_hello, state.codec.decode_tc):
        try:
            decode(data)
        except ValueError:
            pass
    assert set(state.routes(0.1)) >= set(before) - {"n1"}


def test_malformed_examples() -> None:
    codec = Codec({"a": 0, "b": 1})
    for bad in (b"", b"\x01", b"\x02\x01", b"\x01\x01\x00\x01\x00\x09\x01",  # unknown id 9
                b"\x01\x01\x00\x01\x00\x01\x07",  # unknown code
                b"\x01\x03\x7f\xc0\x00\x00\x00\x00\x00\x00\x00\x00",  # NaN position
                b"\x01\x01\x00\x00\x00", b"\x01\x00\x00\x00"):  # trailing byte, wrong encoding
        with pytest.raises(ValueError):
            codec.decode_hello(bad)
    with pytest.raises(ValueError):
        codec.decode_tc(bytes(2000))


def test_seq_newer_wraps() -> None:
    assert seq_newer(1, 0) and not seq_newer(0, 1)
    assert seq_newer(0, 65535) and not seq_newer(65535, 0)
    assert not seq_newer(5, 5)


def test_mpr_heuristic_prefers_sole_providers_and_reach() -> None:
    # me - a - {x, y}; me - b - {y}; me - c - {z}: c is the only way to z, a covers x and y
    mprs = select_mprs("me", {"a", "b", "c"}, {"a": frozenset({"x", "y", "me"}), "b": frozenset({"y"}),
                                               "c": frozenset({"z"})})
    assert mprs == {"a", "c"}


def test_next_hops_ties_go_to_the_smallest_name() -> None:
    g = nx.Graph([("s", "b"), ("s", "a"), ("a", "t"), ("b", "t")])
    assert next_hops(g, "s") == {"a": "a", "b": "b", "t": "a"}
    assert next_hops(nx.Graph(), "s") == {}


def test_time_going_back_is_clamped() -> None:
    state = OlsrState("a")
    state.on_hello("b", OlsrState("b").make_hello(0.0, (0.0, 0.0)), 1.0)
    assert state.heard(0.5) == ["b"] and not math.isinf(state.route_hold)
