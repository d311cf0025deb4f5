"""The drive-bus binary layout and the JSON codecs of the world's buses (link/bus.py)."""

from __future__ import annotations

import struct

import pytest

from link.bus import (
    BusError,
    DriveCommand,
    DriveState,
    Edit,
    PingReading,
    Truth,
    decode_drive_command,
    decode_drive_state,
    decode_edit,
    decode_ping_reply,
    decode_ping_request,
    decode_truth,
    encode_drive_command,
    encode_drive_state,
    encode_edit,
    encode_ping_reply,
    encode_ping_request,
    encode_truth,
)


def test_drive_command_layout_is_the_documented_little_endian_struct() -> None:
    # docs/BUSES.md: ver u8 | n u8 | seq u32 | t f64 | n x duty f32 -> 14 + 4 n bytes
    cmd = DriveCommand(seq=0x01020304, t=1.5, duties=(0.5, -0.25, 1.0))
    data = encode_drive_command(cmd)
    assert len(data) == 14 + 12
    assert data[:6] == bytes([1, 3, 0x04, 0x03, 0x02, 0x01])
    assert struct.unpack("<d3f", data[6:]) == (1.5, 0.5, -0.25, 1.0)
    assert decode_drive_command(data) == cmd


def test_drive_state_layout_is_the_documented_little_endian_struct() -> None:
    # ver u8 | n u8 | flags u8 | pad u8 | seq u32 | cmd_seq u32 | t f64 | n x (i64, f32)
    state = DriveState(
        seq=9, cmd_seq=7, t=2.25, counts=(-5, 0, 2**40), currents_a=(1.5, 0.0, -2.0), watchdog=True
    )
    data = encode_drive_state(state)
    assert len(data) == 20 + 12 * 3
    assert struct.unpack_from("<BBBBIId", data) == (1, 3, 1, 0, 9, 7, 2.25)
    assert struct.unpack_from("<qf", data, 20) == (-5, 1.5)
    assert decode_drive_state(data) == state


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\x02\x03" + bytes(24),
        b"\x01\x03" + bytes(12),
        b"\x01\x00" + bytes(12),
        encode_drive_command(DriveCommand(1, 0.0, (0.1, 0.2, 0.3)))[:-1],
        encode_drive_command(DriveCommand(1, 0.0, (0.1,)))[:-4] + struct.pack("<f", float("nan")),
    ],
)
def test_bad_drive_commands_raise_bus_error(data: bytes) -> None:
    with pytest.raises(BusError):
        decode_drive_command(data)


def test_ping_request_and_reply() -> None:
    assert decode_ping_request(encode_ping_request([3]), 8).sensors == (3,)
    req = decode_ping_request(encode_ping_request([0, 4]), 8)
    assert req.sensors == (0, 4) and not req.single
    for bad, why in [
        (b"{}", "'sensor' or 'sensors'"),
        (b'{"sensor": 8}', "no sensor 8"),
        (b'{"sensors": [1, 1]}', "twice"),
        (b"[", "not JSON"),
        (b'{"sensor": true}', "no sensor True"),
    ]:
        with pytest.raises(BusError, match=why):
            decode_ping_request(bad, 8)
    one = PingReading(sensor=2, t=1.0, echo_s=0.01, range_m=1.715)
    none = PingReading(sensor=6, t=1.0, echo_s=None, range_m=None)
    assert decode_ping_reply(encode_ping_reply([one], single=True)) == (one,)
    assert decode_ping_reply(encode_ping_reply([one, none], single=False)) == (one, none)


def test_truth_and_edit_round_trip() -> None:
    truth = Truth(t=1.0, x=0.5, y=-0.25, heading=3.0, vx=0.1, vy=0.0, omega=-0.5)
    assert decode_truth(encode_truth(truth)) == truth
    with pytest.raises(BusError, match="'omega' must be a number"):
        decode_truth(b'{"t": 0, "x": 0, "y": 0, "heading": 0, "vx": 0, "vy": 0}')
    edit = Edit(op="add", id="b", shape="box", fields={"center_m": [1.0, 2.0], "size_m": [1, 1]})
    assert decode_edit(encode_edit(edit)) == edit
    with pytest.raises(BusError, match="needs an 'id'"):
        decode_edit(b'{"op": "remove"}')
    with pytest.raises(BusError, match="'op' must be one of"):
        decode_edit(b'{"op": "explode"}')
