"""Frames: round trips, a fuzzed decoder, bit errors, resynchronisation (pure, in memory)."""

from __future__ import annotations

import binascii

import numpy as np
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from link.frames import (
    MAX_ENCODED,
    NO_ECHO_MM,
    Ack,
    Deframer,
    FrameError,
    Heartbeat,
    Message,
    SensorCtrl,
    SonarScan,
    decode_frame,
    encode_frame,
)

u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)
u64 = st.integers(0, 2**64 - 1)


@st.composite
def scans(draw: st.DrawFn) -> SonarScan:
    n = draw(st.integers(1, 16))
    ranges = draw(st.lists(st.integers(0, NO_ECHO_MM), min_size=n, max_size=n))
    valid = draw(st.integers(0, (1 << n) - 1))
    # a reading without an echo cannot be valid
    valid &= ~sum(1 << i for i, r in enumerate(ranges) if r == NO_ECHO_MM)
    return SonarScan(draw(u32), draw(u64), tuple(ranges), valid, draw(st.integers(0, (1 << n) - 1)))


heartbeats = st.builds(Heartbeat, u64, u64, u32, u32, u32, u32, u32)
ctrls = st.builds(
    SensorCtrl,
    u16,
    u16,
    st.lists(st.integers(1, 0xFFFF), max_size=16).map(tuple),
    u16,
    st.integers(0, 255),
    st.integers(0, 255),
    u32,
)
acks = st.builds(Ack, u32, st.sampled_from([0, 1, 2]))
messages = st.one_of(scans(), heartbeats, ctrls, acks)


@given(messages, u16)
@settings(max_examples=400, deadline=None)
def test_every_message_round_trips(msg: Message, seq: int) -> None:
    wire = encode_frame(msg, seq)
    # COBS leaves exactly one 0x00: the delimiter at the end
    assert wire.count(0) == 1 and wire[-1] == 0
    assert len(wire) <= MAX_ENCODED + 1
    frame = decode_frame(wire[:-1])
    assert frame.seq == seq and frame.message == msg and frame.size == len(wire)


@given(st.lists(messages, min_size=1, max_size=12), st.data())
@settings(max_examples=100, deadline=None)
def test_chunk_boundaries_mean_nothing(msgs: list[Message], data: st.DataObject) -> None:
    stream = b"".join(encode_frame(m, i) for i, m in enumerate(msgs))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=20)))
    d = Deframer()
    got = []
    prev = 0
    for c in [*cuts, len(stream)]:
        got += d.feed(stream[prev:c])
        prev = c
    assert [f.message for f in got] == msgs
    assert d.resyncs == 0


@given(st.binary(max_size=400))
@settings(max_examples=1000, deadline=None)
def test_decoder_raises_only_its_own_error(data: bytes) -> None:
    try:
        frame = decode_frame(data)
    except FrameError:
        return
    # Accepted: then its CRC really matched.
    body = cobs.decode(data)
    assert binascii.crc_hqx(body[:-2], 0xFFFF) == int.from_bytes(body[-2:], "little")
    assert frame.message is not None


def _stream(n: int) -> tuple[bytes, dict[int, tuple[int, Message]]]:
    """n frames, each tagged with its index (scan id / t_us) so a receiver can look it up."""
    rng = np.random.default_rng(1)
    sent: dict[int, tuple[int, Message]] = {}
    parts = []
    for i in range(n):
        msg: Message
        if i % 5 == 4:
            msg = Heartbeat(i, i * 3, 77, i, i // 2, 5, 1)
        else:
            r = rng.integers(150, 5000, 8)
            msg = SonarScan(i, 1000 * i, tuple(int(x) for x in r), 0xFF, 0xFF)
        sent[i] = (i & 0xFFFF, msg)
        parts.append(encode_frame(msg, i & 0xFFFF))
    return b"".join(parts), sent


def _tag(msg: Message) -> int:
    return msg.scan_id if isinstance(msg, SonarScan) else msg.t_us  # type: ignore[union-attr]


def test_random_bytes_never_crash_the_deframer() -> None:
    rng = np.random.default_rng(2)
    d = Deframer()
    total = 0
    for _ in range(16):  # 4 MiB of noise, in chunks of random size
        block = rng.integers(0, 256, 256 * 1024, dtype=np.uint8).tobytes()
        pos = 0
        while pos < len(block):
            k = int(rng.integers(1, 4096))
            d.feed(block[pos : pos + k])
            pos += k
        total += len(block)
    assert d.bytes_in == total >= 4_000_000
    assert d.resyncs > 0


def test_mutated_streams_never_crash_and_keep_the_untouched_frames() -> None:
    stream, sent = _stream(20_000)  # about 0.8 MB
    rng = np.random.default_rng(3)
    for rep in range(3):  # ~2.4 MB of mutated stream in all
        a = np.frombuffer(stream, dtype=np.uint8).copy()
        idx = rng.choice(a.size, a.size // 200, replace=False)
        a[idx] = rng.integers(0, 256, idx.size, dtype=np.uint8)  # substituted bytes
        keep = rng.random(a.size) > 0.002  # deleted bytes
        mutated = a[keep].tobytes()
        d = Deframer()
        got = d.feed(mutated)
        assert d.resyncs > 0
        # Most frames were not touched and must come through.
        assert len(got) > 0.5 * len(sent), rep


def test_bit_errors_never_yield_a_corrupted_frame() -> None:
    """BER 1e-3 over 100,000 frames: every accepted frame is exactly one that was sent.

    Expectation: a 41-byte scan is 328 bits, so e^-0.328 = 72 % of frames are untouched; CRC-16
    CCITT catches every odd number of flips and every 2- and 3-bit error at these lengths, so a
    bad frame slipping through needs >= 4 flips and a 1/65536 CRC coincidence: ~1e-8 a frame.
    """
    n = 100_000
    stream, sent = _stream(n)
    rng = np.random.default_rng(4)
    a = np.frombuffer(stream, dtype=np.uint8).copy()
    nbits = a.size * 8
    flips = rng.choice(nbits, int(rng.binomial(nbits, 1e-3)), replace=False)
    np.bitwise_xor.at(a, flips // 8, (1 << (flips % 8)).astype(np.uint8))
    d = Deframer()
    got = []
    data = a.tobytes()
    for i in range(0, len(data), 997):
        got += d.feed(data[i : i + 997])
    corrupted = [f for f in got if sent.get(_tag(f.message)) != (f.seq, f.message)]
    assert corrupted == []
    assert 0.6 * n < len(got) < 0.8 * n  # the untouched ~72 %, minus neighbours of a lost 0x00
    assert d.crc_errors + d.framing_errors > 0.15 * n


@given(st.binary(min_size=1, max_size=600), st.booleans())
@settings(max_examples=300, deadline=None)
def test_resynchronises_within_one_frame_after_garbage(garbage: bytes, ends_in_zero: bool) -> None:
    msgs = [SonarScan(i, i, (500,) * 8, 0xFF, 0xFF) for i in range(4)]
    stream = (
        garbage
        + (b"\x00" if ends_in_zero else b"")
        + b"".join(encode_frame(m, i) for i, m in enumerate(msgs))
    )
    got = [f.message for f in Deframer().feed(stream)]
    # The frame the garbage runs into may be lost; every one after it must arrive.
    assert got[-3:] == msgs[1:]
    if ends_in_zero:
        assert got[-4:] == msgs


@given(st.integers(0, 200))
@settings(max_examples=100, deadline=None)
def test_a_receiver_that_starts_mid_frame_counts_no_error(k: int) -> None:
    # The peer was already sending when this receiver started listening: its first bytes are the
    # tail of a frame whose start it never saw. That is not damage on the line, so no error is
    # counted, and every frame after the first 0x00 arrives.
    msgs = [SonarScan(i, i, (500 + i,) * 8, 0xFF, 0xFF) for i in range(3)]
    first = encode_frame(msgs[0], 0)
    k = k % (len(first) - 2) + 1  # a cut that leaves at least one byte before its 0x00
    stream = first[k:] + b"".join(encode_frame(m, i) for i, m in enumerate(msgs[1:], 1))
    d = Deframer()
    got = [f.message for f in d.feed(stream)]
    assert got == msgs[1:]
    assert d.crc_errors == d.framing_errors == d.payload_errors == d.resyncs == 0
    assert d.start_skipped_bytes == len(first) - k - 1  # the tail, without its 0x00
    # Once it has seen a delimiter, the same broken tail is damage like any other.
    d.feed(first[k:])
    assert d.crc_errors + d.framing_errors + d.payload_errors == 1 and d.resyncs == 1


def test_oversized_garbage_is_dropped_and_counted() -> None:
    d = Deframer()
    d.feed(b"\x01" * (3 * MAX_ENCODED))
    got = d.feed(b"\x00" + encode_frame(Ack(7), 1))
    assert [f.message for f in got] == [Ack(7)]
    assert d.resyncs == 1 and d.framing_errors == 1


@pytest.mark.parametrize(
    "msg",
    [
        SonarScan(1, 1, (NO_ECHO_MM,) * 8, 0x01, 0xFF),  # valid without an echo
        SonarScan(1, 1, (100,) * 4, 0x10, 0x0F),  # mask beyond n
        SensorCtrl(0xFF, 0, (0,)),  # empty firing group
    ],
)
def test_illegal_values_with_a_good_crc_are_refused(msg: Message) -> None:
    with pytest.raises(FrameError) as err:
        decode_frame(encode_frame(msg, 0)[:-1])
    assert err.value.kind == "payload"
