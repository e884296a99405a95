"""The frame codec: roundtrip, and every corruption is rejected (hypothesis)."""

from __future__ import annotations

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from testbed.net.frames import (
    BROADCAST,
    HEADER_LEN,
    MAC_LEN,
    MAX_FRAME,
    MAX_PAYLOAD,
    REASONS,
    Frame,
    FrameError,
    Kind,
    decode,
    encode,
)

KEY = b"k" * 32
OTHER = b"o" * 32

frames_st = st.builds(
    Frame,
    kind=st.sampled_from(list(Kind)),
    src=st.integers(0, 0xFFFE),
    dst=st.integers(0, 0xFFFF),
    seq=st.integers(0, 0xFFFFFFFF),
    payload=st.binary(max_size=MAX_PAYLOAD),
)


def keys(key=KEY):
    return lambda src: key


@given(frames_st)
def test_roundtrip(frame):
    data = encode(frame, KEY)
    assert len(data) == HEADER_LEN + len(frame.payload) + MAC_LEN <= MAX_FRAME
    assert decode(data, keys()) == frame
    assert decode(data, None) == frame


@settings(max_examples=300)
@given(frames_st, st.data())
def test_any_byte_mutation_rejected(frame, data):
    wire = bytearray(encode(frame, KEY))
    i = data.draw(st.integers(0, len(wire) - 1))
    flip = data.draw(st.integers(1, 255))
    wire[i] ^= flip
    with pytest.raises(FrameError) as err:
        decode(bytes(wire), keys())
    assert err.value.reason in REASONS


@given(frames_st, st.data())
def test_truncation_rejected(frame, data):
    wire = encode(frame, KEY)
    cut = data.draw(st.integers(0, len(wire) - 1))
    with pytest.raises(FrameError) as err:
        decode(wire[:cut], keys())
    assert err.value.reason in {"short", "length"}
    # also without MAC checking: the length field catches it
    with pytest.raises(FrameError):
        decode(wire[:cut], None)


@given(frames_st)
def test_wrong_key_rejected(frame):
    with pytest.raises(FrameError) as err:
        decode(encode(frame, OTHER), keys())
    assert err.value.reason == "mac"


@given(st.binary(max_size=2000))
def test_random_bytes_never_crash(blob):
    try:
        decode(blob, keys())
    except FrameError as err:
        assert err.reason in REASONS


def test_specific_reasons():
    f = Frame(Kind.HELLO, 3, BROADCAST, 7, b"hi", 12.5)
    wire = encode(f, KEY)
    assert wire[0] == 0x7B and wire[1] == 2 and wire[2] == 1
    assert struct.unpack(">HHIdH", wire[3:21]) == (3, 0xFFFF, 7, 12.5, 2)
    assert decode(wire, keys()).t == 12.5

    def reason(data, key_for=keys()):
        with pytest.raises(FrameError) as err:
            decode(data, key_for)
        return err.value.reason

    assert reason(wire[:10]) == "short"
    assert reason(b"\x7c" + wire[1:]) == "version"
    assert reason(wire[:1] + b"\x01" + wire[2:]) == "version"
    assert reason(wire[:11] + struct.pack(">d", float("nan")) + wire[19:]) == "time"
    assert reason(wire + b"x") == "length"
    big = encode(Frame(Kind.DATA, 1, 2, 3, b"x" * MAX_PAYLOAD), KEY)
    assert reason(big + b"\0" * 10) == "length"
    assert reason(wire[:2] + b"\x09" + wire[3:]) == "kind"
    assert reason(wire, lambda src: None) == "unknown_source"
    assert reason(wire, keys(OTHER)) == "mac"
    with pytest.raises(ValueError):
        Frame(Kind.DATA, 1, 2, 3, b"x" * (MAX_PAYLOAD + 1))
    with pytest.raises(ValueError):
        Frame(Kind.DATA, 0x10000, 2, 3)
    assert f.broadcast and not Frame(Kind.DATA, 1, 2, 3).broadcast


def test_parser_takes_100k_malformed_datagrams():
    """The node side (no MAC check) and the broker side both: only FrameError, never a crash."""
    import random

    rng = random.Random(99)
    templates = [encode(Frame(Kind(1 + i % 3), i, BROADCAST, i, rng.randbytes(i * 7 % 300)), KEY) for i in range(40)]
    reasons = {"ok": 0}
    for i in range(100_000):
        t = templates[i % len(templates)]
        k = i % 5
        if k == 0:
            d = rng.randbytes(rng.randrange(0, 1500))
        elif k == 1:
            d = t[: rng.randrange(0, len(t))]
        elif k == 2:
            d = t + rng.randbytes(rng.randrange(1, 1500))
        elif k == 3:
            j = rng.randrange(len(t))
            d = t[:j] + bytes([t[j] ^ (1 + rng.randrange(255))]) + t[j + 1 :]
        else:
            d = t[:2] + bytes([rng.randrange(256)]) + t[3:]
        for key_for in (None, keys()):
            try:
                decode(d, key_for)
                reasons["ok"] += 1
            except FrameError as err:
                reasons[err.reason] = reasons.get(err.reason, 0) + 1
    assert set(reasons) - {"ok"} <= REASONS
    # every category is seen; without the MAC check, kind rewrites to another valid kind pass
    assert reasons["mac"] > 10_000 and reasons["short"] > 1000 and reasons["length"] > 10_000
