"""Hypothesis: the receiver never stores a wrong picture, and stores the right one once
every chunk has arrived intact, whatever duplicated, reordered, truncated or corrupted
chunks (and garbage) came before."""

import random
import zlib

from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.model.camera import make_picture
from testbed.net import transfer as T

CHUNK = 200
PIC = make_picture("t1", 4, "u2", random.Random(42).randbytes(CHUNK * 7 + 55))  # 8 chunks
OTHER = make_picture("t2", 5, "u1", random.Random(43).randbytes(CHUNK * 3))
OFFER = T.offer_of(PIC, CHUNK)
N = OFFER.n_chunks
PID = OFFER.pid


def chunk_bytes(index: int, data: bytes | None = None, ack_req: bool = True) -> bytes:
    if data is None:
        data = PIC.data[index * CHUNK : (index + 1) * CHUNK]
    return T.encode(T.Chunk(PID, index, data, ack_req))


def fix_crc(raw: bytes) -> bytes:
    return raw[:-4] + T._U32.pack(zlib.crc32(raw[:-4]))


action = st.one_of(
    st.tuples(st.just("good"), st.integers(0, N - 1)),
    st.tuples(st.just("truncate"), st.integers(0, N - 1), st.integers(0, 1300)),
    st.tuples(st.just("flip"), st.integers(0, N - 1), st.integers(0, 10_000), st.integers(1, 255)),
    # corrupted, CRC recomputed: passes decode, only the SHA-256 can tell
    st.tuples(st.just("forge"), st.integers(0, N - 1), st.integers(0, 10_000), st.integers(1, 255)),
    # truncated data, CRC recomputed: a well-formed chunk of the wrong length
    st.tuples(st.just("short"), st.integers(0, N - 1), st.integers(1, CHUNK - 1)),
    st.tuples(st.just("beyond"), st.integers(N, N + 5)),
    st.tuples(st.just("offer"),),
    st.tuples(st.just("other_offer"),),
    st.tuples(st.just("garbage"), st.binary(max_size=64)),
)


def run(inbox: T.Inbox, raw: bytes, now: float) -> None:
    try:
        for reply in inbox.on_message(raw, now):
            T.decode(reply)  # replies are always well-formed
    except T.MessageError:
        pass


def check_store(inbox: T.Inbox) -> None:
    for sha, pic in inbox.store.items():
        assert pic.verify() and pic.sha256 == sha
        if sha == PIC.sha256:
            assert pic == PIC  # data and metadata


def apply(inbox: T.Inbox, act: tuple, now: float) -> None:
    kind = act[0]
    if kind == "good":
        raw = chunk_bytes(act[1])
    elif kind == "truncate":
        full = chunk_bytes(act[1])
        raw = full[: act[2] % len(full)]
    elif kind in ("flip", "forge"):
        raw = bytearray(chunk_bytes(act[1]))
        raw[act[2] % len(raw)] ^= act[3]
        raw = fix_crc(bytes(raw)) if kind == "forge" else bytes(raw)
    elif kind == "short":
        raw = chunk_bytes(act[1], PIC.data[act[1] * CHUNK : act[1] * CHUNK + act[2]])
    elif kind == "beyond":
        raw = chunk_bytes(0)[:-4]
        raw = fix_crc(raw[:11] + T._U32.pack(act[1]) + raw[15:] + b"\0\0\0\0")
    elif kind == "offer":
        raw = T.encode(OFFER)
    elif kind == "other_offer":
        raw = T.encode(T.offer_of(OTHER, CHUNK))
    else:
        raw = act[1]
    run(inbox, raw, now)


@settings(max_examples=300, deadline=None)
@given(st.lists(action, max_size=60), st.randoms(use_true_random=False), st.booleans())
def test_receiver_never_stores_a_wrong_picture_and_stores_the_right_one(actions, rnd, offer_first):
    inbox = T.Inbox()
    if offer_first:
        run(inbox, T.encode(OFFER), 0.0)
    for i, act in enumerate(actions):
        apply(inbox, act, i * 0.01)
        check_store(inbox)
    # Now every chunk arrives intact, shuffled and duplicated, twice over: one pass may
    # complete an assembly poisoned by a forged chunk (rejected, new epoch); the next
    # pass completes a clean one.
    run(inbox, T.encode(OFFER), 1.0)
    for _ in range(2):
        order = [i for i in range(N) for _ in range(rnd.randint(1, 2))]
        rnd.shuffle(order)
        for index in order:
            run(inbox, chunk_bytes(index), 2.0)
            check_store(inbox)
    assert PIC.sha256 in inbox.store
    check_store(inbox)
    assert inbox.stats.pictures_stored == 1
    forged = sum(1 for a in actions if a[0] == "forge")
    assert inbox.stats.pictures_rejected <= forged


@settings(max_examples=100, deadline=None)
@given(st.permutations(list(range(N))))
def test_any_order_of_intact_chunks_is_stored_with_no_rejection(order):
    inbox = T.Inbox()
    run(inbox, T.encode(OFFER), 0.0)
    for index in order:
        run(inbox, chunk_bytes(index), 0.0)
    assert inbox.store[PIC.sha256] == PIC and inbox.stats.pictures_rejected == 0
    assert not inbox.partial


@settings(max_examples=200, deadline=None)
@given(st.lists(st.binary(max_size=1400), max_size=30))
def test_random_datagrams_only_raise_value_error(datagrams):
    inbox = T.Inbox()
    for raw in datagrams:
        try:
            inbox.on_message(raw, 0.0)
        except ValueError:
            pass
    assert not inbox.store
