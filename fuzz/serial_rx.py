"""Coverage-guided fuzzing of the serial line's receive side with atheris (issue 14, item 4).

An input is what a broken cable could hand a host's receive interrupt: any bytes, or frames
whose CRC is right but whose contents are anything (so the fuzzer gets past the CRC), cut into
chunks of any size, into a real SerialEndpoint on a virtual clock, followed by an idle 0x00 and
two good frames. For every input: nothing raises in the receive task (a bad frame is counted
and dropped); the two good frames after the garbage are both decoded, with at most the
garbage's own last candidate counted as an error (resynchronisation within one frame); and the
endpoint's counts agree with its deframer's (every byte in, every frame taken). The hypothesis
tests in tests/test_link_frames.py check the same properties on random inputs; this finds the
inputs coverage leads to.

    .venv/bin/python -m fuzz serial_rx SCRATCH fuzz/corpus/serial_rx -max_total_time=300

Inputs that once broke a property are kept in fuzz/corpus/serial_rx and replayed by
tests/test_fuzz_corpus.py on every `make test`.
"""

from __future__ import annotations

import binascii
import functools

from cobs import cobs

from link.endpoint import SerialEndpoint
from link.frames import CRC, MAX_BODY, Heartbeat, SonarScan, encode_frame
from link.line import memory_line
from omnilab.robot import Robot, load_robot
from omnilab.runtime import Scheduler, Tick, VirtualClock


@functools.cache
def _robot() -> Robot:
    """The default robot, loaded once for all inputs."""
    return load_robot()


def tail(seq: int) -> bytes:
    """An idle 0x00 and two good frames: what must come through after any garbage."""
    scan = SonarScan(7, 1000, (500,) * 8, 0xFF, 0xFF)
    beat = Heartbeat(2000, 1, 0, 0, 0, 0, 0)
    return b"\x00" + encode_frame(scan, seq) + encode_frame(beat, (seq + 1) & 0xFFFF)


def framed(data: bytes) -> bytes:
    """`data` as records (a length byte, then that many body bytes: version, type, sequence,
    payload), each closed with its right CRC and COBS-encoded: frames that pass the CRC, so
    that the payload checks and the endpoint's handling behind them are fuzzed too (random
    bytes pass a CRC-16 once in 65,536 candidates)."""
    out = bytearray()
    pos = 0
    while pos < len(data):
        n = data[pos] % (MAX_BODY - CRC.size) + 1
        body = data[pos + 1 : pos + 1 + n]
        pos += 1 + n
        out += cobs.encode(body + CRC.pack(binascii.crc_hqx(body, 0xFFFF))) + b"\x00"
    return bytes(out)


def check(data: bytes) -> None:
    """Feed `data` and the tail; raise AssertionError if a property fails (any other exception
    is the receive path's own). The first byte says how: bit 0 random bytes or frames with good
    CRCs (`framed`), bit 1 which end receives (IPC-1, or IPC-2, which applies sensor
    commands), the rest the chunk size; the virtual clock moves 1 ms per chunk."""
    mode = data[0] if data else 0
    stream = framed(data[1:]) if mode & 1 else data[1:]
    role = "ipc2" if mode & 2 else "ipc1"
    chunk = (mode >> 2) * 4 + 1
    clock = VirtualClock()
    sched = Scheduler(clock, 0.001)
    far_end, near_end = memory_line()
    endpoint = SerialEndpoint(_robot(), role, near_end, clock, sched, seed=1)
    endpoint.on_command = lambda _cmd: 0  # IPC-2 applies it (status OK)
    for i in range(0, len(stream), chunk):
        far_end.send(stream[i : i + chunk])
        endpoint._rx_task(Tick(i, clock.now(), 0.001))  # the task as the scheduler runs it
        clock.advance(0.001)
    d = endpoint.deframer
    errors = d.crc_errors + d.framing_errors + d.payload_errors
    frames = d.frames
    far_end.send(tail(len(data) & 0xFFFF))
    endpoint._rx_task(Tick(len(stream), clock.now(), 0.001))
    assert d.frames == frames + 2, ("the two good frames after the garbage", frames, d.frames)
    # The idle 0x00 ends the garbage's last candidate frame (one error at most); the good
    # frames after it add none.
    more = d.crc_errors + d.framing_errors + d.payload_errors - errors
    assert more <= 1, ("errors counted in the tail", errors, more)
    stats = endpoint.stats
    assert d.bytes_in == len(stream) + len(tail(0)), "every byte in"
    assert stats.frames_good == d.frames, (stats.frames_good, d.frames)
