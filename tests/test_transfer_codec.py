"""The transfer codec: compact, round-trips, and rejects anything malformed with ValueError."""

import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.model.camera import make_picture
from testbed.net import packets
from testbed.net import transfer as T

SHA = "ab" * 32
PID = bytes.fromhex(SHA)[:8]

SAMPLES = [
    T.Inventory((), False),
    T.Inventory((PID, b"\x01" * 8), True),
    T.Inventory((PID,), False, True),
    T.Offer(SHA, 48_000, T.CHUNK_SIZE, "t1", 3, "u1"),
    T.Chunk(PID, 7, b"\x00\xff" * 100, True, 5),
    T.Chunk(PID, 0, b"x" * T.CHUNK_SIZE),
    T.Ack(PID, 3, 10, (12, 13, 40), (13, 1)),
    T.Ack(PID, 0, 0),
    T.Done(SHA),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    raw = T.encode(msg)
    assert len(raw) <= T.MAX_MESSAGE
    assert T.decode(raw) == msg


def test_a_full_chunk_fills_but_never_exceeds_the_message_budget():
    assert len(T.encode(T.Chunk(PID, 2**32 - 1, b"x" * T.CHUNK_SIZE))) == T.MAX_MESSAGE == 1300
    assert T.MAX_MESSAGE <= packets.MAX_BODY  # a message fits one sealed packet of one frame
    with pytest.raises(ValueError):
        T.encode(T.Chunk(PID, 0, b"x" * (T.CHUNK_SIZE + 1)))


def test_a_full_inventory_fits():
    inv = T.Inventory(tuple(i.to_bytes(8, "big") for i in range(T.MAX_INVENTORY)), True)
    assert len(T.encode(inv)) <= T.MAX_MESSAGE
    assert T.decode(T.encode(inv)) == inv
    with pytest.raises(ValueError):
        T.encode(T.Inventory(inv.pids + (b"\x00" * 8,)))


def test_encode_refuses_names_that_could_not_become_file_names():
    for bad in ("../etc", "T1", "", "a" * 33):
        with pytest.raises(ValueError):
            T.encode(T.Offer(SHA, 10, 100, bad, 0, "u1"))


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_truncation_and_every_bit_flip_is_rejected(msg):
    raw = T.encode(msg)
    for n in range(len(raw)):
        with pytest.raises(T.MessageError):
            T.decode(raw[:n])
    for i in range(len(raw)):
        for bit in (0x01, 0x80):
            bad = bytearray(raw)
            bad[i] ^= bit
            with pytest.raises(T.MessageError):
                T.decode(bytes(bad))


def _with_crc(head: bytes) -> bytes:
    return head + struct.pack(">I", zlib.crc32(head))


@pytest.mark.parametrize(
    "head, reason",
    [
        (bytes([0x00, 0x11, 0, 0, 0]), "magic"),
        (bytes([T.MAGIC, 0x21, 0, 0, 0]), "version"),
        (bytes([T.MAGIC, 0x19, 0, 0, 0]), "kind"),
        (bytes([T.MAGIC, 0x11, 0, 0, 2]) + b"\x00" * 8, "length"),  # count 2, one pid
        (bytes([T.MAGIC, 0x15]) + b"\x00" * 31, "length"),  # DONE, short sha
        (bytes([T.MAGIC, 0x12]) + bytes.fromhex(SHA) + struct.pack(">IHi", 0, 100, 0) + b"\x02t1\x02u1", "geometry"),
        (bytes([T.MAGIC, 0x12]) + bytes.fromhex(SHA) + struct.pack(">IHi", 10, 9999, 0) + b"\x02t1\x02u1", "geometry"),
        (bytes([T.MAGIC, 0x12]) + bytes.fromhex(SHA) + struct.pack(">IHi", 10, 100, 0) + b"\x02T1\x02u1", "name"),
        (bytes([T.MAGIC, 0x12]) + bytes.fromhex(SHA) + struct.pack(">IHi", 10, 100, 0) + b"\x02t1\x09u1", "length"),
        (bytes([T.MAGIC, 0x13, 1]) + PID + b"\x00\x00\x00\x01", "length"),  # chunk without data
        (bytes([T.MAGIC, 0x14]) + PID + struct.pack(">HIBIH", 0, 0, 0, 0, 9) + b"\x00", "length"),  # bitmap short
        (bytes([T.MAGIC, 0x14]) + PID + struct.pack(">HIBIH", 0, 2**32 - 1, 3, 0, 0), "echo"),
    ],
)
def test_structural_errors_behind_a_valid_crc(head, reason):
    with pytest.raises(T.MessageError) as err:
        T.decode(_with_crc(head))
    assert err.value.reason == reason
    assert isinstance(err.value, ValueError)


def _decode_only_value_error(data: bytes) -> None:
    try:
        msg = T.decode(data)
    except T.MessageError:
        return
    # Whatever decodes is a well-formed message that encodes back to the same bytes' meaning.
    assert T.decode(T.encode(msg)) == msg


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=1400))
def test_fuzz_random_bytes(data):
    _decode_only_value_error(data)


@settings(max_examples=400, deadline=None)
@given(st.integers(1, 5), st.binary(max_size=1300))
def test_fuzz_random_bodies_with_a_valid_header_and_crc(kind, body):
    # The CRC would hide parser bugs from random bytes; here it is always right.
    _decode_only_value_error(_with_crc(bytes([T.MAGIC, 0x10 | kind]) + body))


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(SAMPLES), st.data())
def test_fuzz_mutated_messages_with_fixed_crc(msg, data):
    raw = bytearray(T.encode(msg)[:-4])
    for _ in range(data.draw(st.integers(1, 4))):
        op = data.draw(st.sampled_from(["flip", "cut", "grow"]))
        if op == "flip" and raw:
            i = data.draw(st.integers(0, len(raw) - 1))
            raw[i] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del raw[data.draw(st.integers(0, len(raw))) :]
        else:
            raw += data.draw(st.binary(min_size=1, max_size=20))
    _decode_only_value_error(_with_crc(bytes(raw)))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31), st.sets(st.integers(1, T.MAX_ACK_BITS), max_size=50), st.integers(0, 65535))
def test_ack_bitmaps_round_trip(cum, offsets, epoch):
    ack = T.Ack(PID, epoch, cum, tuple(sorted(cum + o for o in offsets)))
    assert T.decode(T.encode(ack)) == ack


def test_offer_of_a_picture_carries_its_metadata():
    pic = make_picture("t3", 9, "u2", b"\x89PNG" + b"z" * 5000)
    offer = T.decode(T.encode(T.offer_of(pic)))
    assert (offer.target, offer.taken_step, offer.taken_by, offer.sha256, offer.size) == ("t3", 9, "u2", pic.sha256, 5004)
    assert offer.n_chunks == -(-5004 // T.CHUNK_SIZE)
