"""Origin authentication (pure): seals that only their origin can make, and freshness."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.net import origin, packets
from testbed.net.origin import AuthError, Freshness, Sealer, Window

A, B, C = origin.new_keypair(), origin.new_keypair(), origin.new_keypair()
KEYS = {1: A[1], 2: B[1], 3: C[1]}


def sealers() -> tuple[Sealer, Sealer]:
    return Sealer(1, A[0], KEYS), Sealer(2, B[0], KEYS)


def test_a_seal_opens_for_every_receiver_with_the_origins_public_key() -> None:
    a, b = sealers()
    sealed = a.seal(b"ctx", b"hello", stream=2, t=5.0)
    assert len(sealed) == len(b"hello") + origin.OVERHEAD == 5 + 76
    for receiver in (b, Sealer(3, C[0], KEYS)):
        opened = receiver.open("plan", b"ctx", 1, sealed, Freshness(30.0), 1, now=5.5)
        assert (opened.body, opened.counter, opened.t) == (b"hello", 1, 5.0)
        assert receiver.accepted["plan"] == 1


@pytest.mark.parametrize("where", ["body", "counter", "time", "signature"])
def test_any_changed_byte_breaks_the_seal(where: str) -> None:
    a, b = sealers()
    sealed = bytearray(a.seal(b"ctx", b"hello world", stream=2, t=5.0))
    index = {"body": 0, "counter": 11 + 3, "time": 11 + 4 + 7, "signature": len(sealed) - 1}[where]
    sealed[index] ^= 0x01
    with pytest.raises(AuthError) as err:
        b.open("plan", b"ctx", 1, bytes(sealed), Freshness(30.0), 1, now=5.0)
    assert err.value.reason == "signature"
    assert b.rejected[("plan", "signature")] == 1 and b.accepted["plan"] == 0


def test_another_context_another_origin_or_a_stranger_is_refused() -> None:
    a, b = sealers()
    sealed = a.seal(b"dst=2", b"x", stream=2, t=0.0)
    with pytest.raises(AuthError, match="signature"):
        b.verify("plan", b"dst=3", 1, sealed)  # moved to another destination
    with pytest.raises(AuthError, match="signature"):
        b.verify("plan", b"dst=2", 3, sealed)  # claimed for another origin
    with pytest.raises(AuthError, match="unknown_origin"):
        b.verify("plan", b"dst=2", 99, sealed)
    with pytest.raises(AuthError, match="short"):
        b.verify("plan", b"dst=2", 1, sealed[:40])
    # A relay's own key does not make home's seal: the forger's signature fails.
    forged = b.seal(b"dst=3", b"x", stream=3, t=0.0)
    with pytest.raises(AuthError, match="signature"):
        Sealer(3, C[0], KEYS).verify("plan", b"dst=3", 1, forged)
    assert b.figures() == {"plan_short": 1, "plan_signature": 2, "plan_unknown_origin": 1}


def test_replays_and_stale_or_future_messages_are_refused() -> None:
    a, b = sealers()
    fresh = Freshness(max_age_s=10.0, future_s=1.0, window=8)
    m = [a.seal(b"c", bytes([i]), stream=2, t=float(i)) for i in range(12)]
    b.open("k", b"c", 1, m[5], fresh, 1, now=6.0)
    b.open("k", b"c", 1, m[3], fresh, 1, now=6.0)  # overtaken, within the window: fine
    for sealed, now, reason in [(m[5], 6.0, "replay"), (m[3], 6.5, "replay"), (m[11], 6.0, "future"),
                                (m[0], 10.5, "stale")]:
        with pytest.raises(AuthError) as err:
            b.open("k", b"c", 1, sealed, fresh, 1, now=now)
        assert err.value.reason == reason
    b.open("k", b"c", 1, m[11], fresh, 1, now=11.0)
    with pytest.raises(AuthError, match="stale"):  # more than the window below the highest
        b.open("k", b"c", 1, m[2], fresh, 1, now=11.0)
    assert b.accepted["k"] == 3
    assert b.rejected == {("k", "replay"): 2, ("k", "future"): 1, ("k", "stale"): 2}


def test_streams_are_apart() -> None:
    a, _ = sealers()
    fresh = Freshness(30.0)
    one, two = a.seal(b"", b"1", stream=2, t=0.0), a.seal(b"", b"2", stream=3, t=0.0)
    c = Sealer(3, C[0], KEYS)
    c.open("k", b"", 1, one, fresh, ("from 1 to 2"), 0.0)  # both carry counter 1: each in its own stream
    c.open("k", b"", 1, two, fresh, ("from 1 to 3"), 0.0)


def test_flood_copies_are_verified_once_and_an_altered_copy_still_fails(monkeypatch) -> None:
    a, b = sealers()
    sealed = a.seal(b"T", b"link state", stream="tc", t=0.0)
    calls = []
    real = origin._sodium.crypto_sign_open
    monkeypatch.setattr(origin._sodium, "crypto_sign_open", lambda m, k: calls.append(1) or real(m, k))
    for _ in range(5):
        b.verify("tc", b"T", 1, sealed, flood=True)
    assert len(calls) == 1
    altered = b"link stat!" + sealed[10:]  # the same signature on other bytes
    with pytest.raises(AuthError, match="signature"):
        b.verify("tc", b"T", 1, altered, flood=True)
    assert len(calls) == 2


def test_a_sealer_refuses_a_public_key_that_is_not_its_seeds() -> None:
    with pytest.raises(ValueError, match="not this seed"):
        Sealer(1, A[0], {1: B[1]})
    with pytest.raises(ValueError, match="seed"):
        Sealer(1, b"short", KEYS)


def test_a_sealed_packet_fills_exactly_one_frame() -> None:
    from testbed.net import frames, routing, transfer

    assert packets.MAX_BODY + packets.OVERHEAD == frames.MAX_PAYLOAD
    assert transfer.MAX_MESSAGE <= packets.MAX_BODY
    assert routing.SEAL_ROOM == origin.OVERHEAD  # a sealed TC fits a frame too


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 60), max_size=80), st.integers(1, 16))
def test_the_window_agrees_with_a_plain_model(counters: list[int], size: int) -> None:
    w, seen, top = Window(), set(), 0
    for c in counters:
        if c == 0 or (c <= top and top - c >= size):
            expect = "stale"
        elif c in seen:
            expect = "replay"
        else:
            expect = None
        assert w.admit(c, size) == expect
        if expect is None:
            seen.add(c)
            top = max(top, c)


def test_flood_copies_within_the_hold_time_are_copies_and_later_ones_replays() -> None:
    """A TC heard again from another neighbour is a copy for the routing's duplicate check,
    however it came first (a neighbour routing does not listen to leaves it unprocessed);
    the same bytes past the hold time of the receiver's first sight are a replay."""
    a, _ = sealers()
    for fresh in (Freshness(None, window=64), Freshness(6.0, window=64)):
        m = [origin.split(a.seal(b"T", bytes([i]), stream="tc", t=float(i)))[1:3] for i in range(3)]
        assert fresh.admit_copy(1, *m[1], now=1.0, hold_s=6.0) is False  # new
        assert fresh.admit_copy(1, *m[1], now=3.0, hold_s=6.0) is True  # a copy
        assert fresh.admit_copy(1, *m[0], now=3.0, hold_s=6.0) is False  # overtaken: new
        assert fresh.admit_copy(1, *m[2], now=7.5, hold_s=6.0) is False  # prunes counter 1
        with pytest.raises(AuthError) as err:
            fresh.admit_copy(1, *m[1], now=7.5, hold_s=6.0)
        assert err.value.reason == ("replay" if fresh.max_age_s is None else "stale")
        assert fresh.admit_copy(2, *m[2], now=7.5, hold_s=6.0) is False  # another origin's stream


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 20), st.floats(0, 3)), max_size=60))
def test_a_counter_is_new_once_then_copies_until_the_hold_time_then_refused(events) -> None:
    fresh, now, first = Freshness(None, window=64), 0.0, {}
    for counter, dt in events:
        now += dt
        if counter not in first:
            assert fresh.admit_copy("o", counter, 0.0, now, hold_s=6.0) is False
            first[counter] = now
        elif now - first[counter] <= 6.0:
            assert fresh.admit_copy("o", counter, 0.0, now, hold_s=6.0) is True
        else:
            with pytest.raises(AuthError):
                fresh.admit_copy("o", counter, 0.0, now, hold_s=6.0)


def test_a_packet_tag_opens_only_at_its_destination_and_only_from_its_origin() -> None:
    """seal_to: a key only origin and destination can derive; a third node (a relay that
    holds its own key and every public key) can neither check nor forge it."""
    a, b = sealers()
    c = Sealer(3, C[0], KEYS)
    assert a.pair_key(2) == b.pair_key(1) != c.pair_key(1)
    sealed = a.seal_to(2, b"ctx", b"plan", stream=2, t=1.0)
    assert len(sealed) == 4 + origin.PAIR_OVERHEAD == 4 + 28
    fresh = Freshness(30.0)
    assert b.open_from("plan", b"ctx", 1, sealed, fresh, 1, now=1.5).body == b"plan"
    with pytest.raises(AuthError, match="replay"):
        b.open_from("plan", b"ctx", 1, sealed, fresh, 1, now=1.5)
    forged = c.seal_to(2, b"ctx", b"plan", stream=2, t=1.0)  # C in A's name, with the key it has with B
    for wrong in (forged, sealed[:-1] + bytes([sealed[-1] ^ 1]), b"plan" + sealed[4:-16] + bytes(16)):
        with pytest.raises(AuthError, match="signature"):
            b.open_from("plan", b"ctx", 1, wrong, Freshness(30.0), 1, now=1.5)
    with pytest.raises(AuthError, match="signature"):  # another context (moved, or reflected back)
        b.open_from("plan", b"other", 1, sealed, Freshness(30.0), 1, now=1.5)
    with pytest.raises(AuthError, match="signature"):  # C cannot open what A sent B
        c.open_from("plan", b"ctx", 1, sealed, Freshness(30.0), 1, now=1.5)
    with pytest.raises(AuthError, match="unknown_origin"):
        b.open_from("plan", b"ctx", 99, sealed, Freshness(30.0), 1, now=1.5)
    with pytest.raises(AuthError, match="short"):
        b.open_from("plan", b"ctx", 1, sealed[:20], Freshness(30.0), 1, now=1.5)
    assert b.rejected[("plan", "signature")] == 4 and b.accepted["plan"] == 1
