"""Frames and messages of the serial line: plain encode/decode functions, no I/O.

A frame on the wire is ``COBS(ver u8 | type u8 | seq u16 | payload | crc16 u16) 0x00``, all
little-endian, CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, `binascii.crc_hqx`) over every byte
before it. COBS removes every 0x00 from the body, so 0x00 only ever marks a frame's end and a
receiver that lost its place resynchronises on the next one. The byte layout of every payload is
in docs/LINK.md; the struct formats below are that table.

`decode_frame` is the only door in: given any bytes it either returns a `Frame` whose CRC matched
and whose payload has exactly its type's layout and legal values, or raises `FrameError` (with a
`kind` of "framing", "crc" or "payload" so the receiver can count it), nothing else.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from typing import ClassVar

from cobs import cobs

VERSION = 1
NO_ECHO_MM = 0xFFFF  # range value of a sensor that heard no echo
MAX_SENSORS = 16  # the masks are u16
MAX_RANGE_MM = 0xFFFE
HEADER = struct.Struct("<BBH")  # ver, type, seq
CRC = struct.Struct("<H")
MAX_BODY = 128  # longest unencoded frame (header + payload + crc) any message produces
MAX_ENCODED = MAX_BODY + MAX_BODY // 254 + 1  # COBS overhead: one byte per 254, plus one


class MsgType(IntEnum):
    SONAR_SCAN = 1
    HEARTBEAT = 2
    SENSOR_CTRL = 3
    ACK = 4


class FrameError(ValueError):
    """A byte string that is not a valid frame. `kind`: "framing", "crc" or "payload"."""

    def __init__(self, kind: str, message: str):
        self.kind = kind
        super().__init__(f"{kind}: {message}")


def _mask_ok(mask: int, n: int) -> bool:
    return 0 <= mask < (1 << n)


@dataclass(frozen=True)
class SonarScan:
    """IPC-2 -> IPC-1: one scan of the ring.

    `ranges_mm[i]` is sensor i's filtered range in mm, or NO_ECHO_MM; bit i of `valid_mask` says
    whether that reading may be used, bit i of `fired_mask` whether sensor i fired in this scan.
    `t_us` is the sender's clock when the scan was completed.
    """

    TYPE: ClassVar[MsgType] = MsgType.SONAR_SCAN
    _HEAD: ClassVar[struct.Struct] = struct.Struct("<IQBHH")  # scan id, t_us, n, valid, fired

    scan_id: int
    t_us: int
    ranges_mm: tuple[int, ...]
    valid_mask: int
    fired_mask: int

    def pack(self) -> bytes:
        n = len(self.ranges_mm)
        head = self._HEAD.pack(self.scan_id, self.t_us, n, self.valid_mask, self.fired_mask)
        return head + struct.pack(f"<{n}H", *self.ranges_mm)

    @classmethod
    def unpack(cls, payload: bytes) -> SonarScan:
        hs = cls._HEAD.size
        if len(payload) < hs:
            raise FrameError("payload", f"SONAR_SCAN of {len(payload)} bytes")
        scan_id, t_us, n, valid, fired = cls._HEAD.unpack_from(payload)
        if not 1 <= n <= MAX_SENSORS or len(payload) != hs + 2 * n:
            raise FrameError("payload", f"SONAR_SCAN with n={n} in {len(payload)} bytes")
        ranges = struct.unpack_from(f"<{n}H", payload, hs)
        if not (_mask_ok(valid, n) and _mask_ok(fired, n)):
            raise FrameError("payload", "SONAR_SCAN mask names a sensor beyond n")
        for i, r in enumerate(ranges):
            if r == NO_ECHO_MM and (valid >> i) & 1:
                raise FrameError("payload", f"SONAR_SCAN sensor {i} valid without an echo")
        return cls(scan_id, t_us, tuple(ranges), valid, fired)


@dataclass(frozen=True)
class Heartbeat:
    """Both ways, every `serial.heartbeat_period_s`: I am alive, and what I have counted.

    `echo_t_us` is the `t_us` of the last heartbeat received from the peer and `echo_delay_us`
    how long ago (on this sender's clock) it arrived, so the peer gets a round-trip time and a
    clock offset without synchronised clocks (the NTP exchange). Counters wrap at 2**32.
    """

    TYPE: ClassVar[MsgType] = MsgType.HEARTBEAT
    _FMT: ClassVar[struct.Struct] = struct.Struct("<QQIIIII")

    t_us: int
    echo_t_us: int
    echo_delay_us: int
    tx_frames: int
    rx_good: int
    rx_crc_errors: int
    rx_gaps: int

    def pack(self) -> bytes:
        return self._FMT.pack(
            self.t_us,
            self.echo_t_us,
            self.echo_delay_us,
            self.tx_frames & 0xFFFFFFFF,
            self.rx_good & 0xFFFFFFFF,
            self.rx_crc_errors & 0xFFFFFFFF,
            self.rx_gaps & 0xFFFFFFFF,
        )

    @classmethod
    def unpack(cls, payload: bytes) -> Heartbeat:
        if len(payload) != cls._FMT.size:
            raise FrameError("payload", f"HEARTBEAT of {len(payload)} bytes")
        return cls(*cls._FMT.unpack(payload))


@dataclass(frozen=True)
class SensorCtrl:
    """IPC-1 -> IPC-2: what to fire, how often, and how to filter. Sent reliably (ACKed).

    `cmd_id` identifies the command across retransmissions (the receiver applies each id once);
    `send_reliable` fills it in. `firing_groups` are bitmasks of sensors fired together, in order;
    `period_ms` is the scan period (0: as fast as the acoustics allow).
    """

    TYPE: ClassVar[MsgType] = MsgType.SENSOR_CTRL
    _HEAD: ClassVar[struct.Struct] = struct.Struct("<IHHHBBB")

    enable_mask: int
    period_ms: int = 0
    firing_groups: tuple[int, ...] = ()
    gate_mm: int = 500
    max_misses: int = 3
    median_window: int = 3
    cmd_id: int = 0

    def pack(self) -> bytes:
        g = self.firing_groups
        head = self._HEAD.pack(
            self.cmd_id,
            self.enable_mask,
            self.period_ms,
            self.gate_mm,
            self.max_misses,
            self.median_window,
            len(g),
        )
        return head + struct.pack(f"<{len(g)}H", *g)

    @classmethod
    def unpack(cls, payload: bytes) -> SensorCtrl:
        hs = cls._HEAD.size
        if len(payload) < hs:
            raise FrameError("payload", f"SENSOR_CTRL of {len(payload)} bytes")
        cmd_id, enable, period, gate, misses, window, ng = cls._HEAD.unpack_from(payload)
        if ng > MAX_SENSORS or len(payload) != hs + 2 * ng:
            raise FrameError("payload", f"SENSOR_CTRL with {ng} groups in {len(payload)} bytes")
        groups = struct.unpack_from(f"<{ng}H", payload, hs)
        if any(gr == 0 for gr in groups):
            raise FrameError("payload", "SENSOR_CTRL with an empty firing group")
        return cls(enable, period, tuple(groups), gate, misses, window, cmd_id)


class AckStatus(IntEnum):
    OK = 0
    REJECTED = 1  # understood but not applicable (e.g. a sensor that does not exist)
    UNSUPPORTED = 2


@dataclass(frozen=True)
class Ack:
    """The answer to a reliable command: which `cmd_id`, and whether it was applied."""

    TYPE: ClassVar[MsgType] = MsgType.ACK
    _FMT: ClassVar[struct.Struct] = struct.Struct("<IB")

    cmd_id: int
    status: int = AckStatus.OK

    def pack(self) -> bytes:
        return self._FMT.pack(self.cmd_id, self.status)

    @classmethod
    def unpack(cls, payload: bytes) -> Ack:
        if len(payload) != cls._FMT.size:
            raise FrameError("payload", f"ACK of {len(payload)} bytes")
        cmd_id, status = cls._FMT.unpack(payload)
        if status not in AckStatus._value2member_map_:
            raise FrameError("payload", f"ACK with unknown status {status}")
        return cls(cmd_id, status)


Message = SonarScan | Heartbeat | SensorCtrl | Ack
_BY_TYPE: dict[int, type[SonarScan] | type[Heartbeat] | type[SensorCtrl] | type[Ack]] = {
    int(c.TYPE): c for c in (SonarScan, Heartbeat, SensorCtrl, Ack)
}


@dataclass(frozen=True)
class Frame:
    """A decoded frame: its sequence number and its message."""

    seq: int
    message: Message
    size: int = field(default=0, compare=False)  # encoded bytes on the wire, delimiter included


def encode_frame(message: Message, seq: int) -> bytes:
    """The bytes on the wire for `message` with sequence number `seq` (mod 2**16), 0x00 last.

    Raises `struct.error`/`ValueError` for a message whose fields do not fit its layout: that is a
    bug of the sender, caught where the message is made, never on the wire.
    """
    body = HEADER.pack(VERSION, int(message.TYPE), seq & 0xFFFF) + message.pack()
    if len(body) + CRC.size > MAX_BODY:
        raise ValueError(f"{message.TYPE.name} frame of {len(body) + 2} bytes exceeds {MAX_BODY}")
    body += CRC.pack(binascii.crc_hqx(body, 0xFFFF))
    return bytes(cobs.encode(body)) + b"\x00"


def decode_frame(encoded: bytes) -> Frame:
    """Decode one frame's COBS bytes (without the 0x00 delimiter). Raises only `FrameError`."""
    if not 0 < len(encoded) <= MAX_ENCODED:
        raise FrameError("framing", f"{len(encoded)} encoded bytes")
    try:
        body = cobs.decode(encoded)
    except Exception as exc:  # cobs.DecodeError, or anything the C extension throws
        raise FrameError("framing", f"bad COBS ({exc})") from None
    if len(body) < HEADER.size + CRC.size:
        raise FrameError("framing", f"{len(body)}-byte body is shorter than header and CRC")
    (crc,) = CRC.unpack_from(body, len(body) - CRC.size)
    if binascii.crc_hqx(body[: -CRC.size], 0xFFFF) != crc:
        raise FrameError("crc", "CRC mismatch")
    ver, typ, seq = HEADER.unpack_from(body)
    if ver != VERSION:
        raise FrameError("payload", f"version {ver}, expected {VERSION}")
    cls = _BY_TYPE.get(typ)
    if cls is None:
        raise FrameError("payload", f"unknown message type {typ}")
    try:
        message = cls.unpack(bytes(body[HEADER.size : -CRC.size]))
    except FrameError:
        raise
    except Exception as exc:  # struct.error cannot happen after the length checks; be sure
        raise FrameError("payload", f"{cls.TYPE.name}: {exc}") from None
    return Frame(seq=seq, message=message, size=len(encoded) + 1)


class Deframer:
    """The receiver's byte state machine: bytes in, decoded frames and error counts out.

    Two states: COLLECT (bytes since the last 0x00 form the candidate frame) and HUNT (the
    candidate grew past the longest legal frame, so it is garbage; skip to the next 0x00). Every
    0x00 ends a candidate; a candidate that does not decode is counted and dropped, and the
    machine starts afresh after that 0x00 (a resync). Chunk boundaries mean nothing: `feed` may
    be called with any split of the stream. Scanning uses `bytes.find`, so millions of bytes a
    second pass through it.

    A receiver that starts listening mid-frame (its process came up while the peer was already
    sending) cannot tell where that frame began: until the first 0x00 it has seen, a candidate
    that does not decode is the tail of a frame sent before it listened, dropped without an error
    (its bytes counted in `start_skipped_bytes`); one that decodes is a frame like any other.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._hunting = False
        self._synced = False  # a 0x00 seen: candidates now start at a frame boundary
        self.bytes_in = 0
        self.frames = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.payload_errors = 0
        self.resyncs = 0  # times bytes were thrown away and the machine restarted at a 0x00
        self.start_skipped_bytes = 0  # a partial frame before the first 0x00 ever seen

    def feed(self, data: bytes) -> list[Frame]:
        """Consume `data`; return the valid frames completed in it, in order."""
        self.bytes_in += len(data)
        out: list[Frame] = []
        pos = 0
        n = len(data)
        while pos < n:
            end = data.find(b"\x00", pos)
            if end < 0:
                if not self._hunting:
                    self._buf += data[pos:]
                    if len(self._buf) > MAX_ENCODED:
                        self._buf.clear()
                        self._hunting = True
                break
            if self._hunting:
                self._hunting = False  # longer than any frame: garbage, even at the start
                self.framing_errors += 1
                self.resyncs += 1
            else:
                if self._buf:
                    self._buf += data[pos:end]
                    candidate = bytes(self._buf)
                    self._buf.clear()
                else:
                    candidate = data[pos:end]
                if candidate:  # an empty candidate is an idle 0x00, not an error
                    self._take(candidate, out)
            self._synced = True
            pos = end + 1
        return out

    def _take(self, candidate: bytes, out: list[Frame]) -> None:
        try:
            frame = decode_frame(candidate)
        except FrameError as err:
            if not self._synced:
                self.start_skipped_bytes += len(candidate)
                return
            self.resyncs += 1
            if err.kind == "crc":
                self.crc_errors += 1
            elif err.kind == "framing":
                self.framing_errors += 1
            else:
                self.payload_errors += 1
            return
        self.frames += 1
        out.append(frame)
