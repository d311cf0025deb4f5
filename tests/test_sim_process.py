"""`omnilab sim` as a real process over Zenoh on loopback: duties in, encoders, truth, pings out."""

from __future__ import annotations

import itertools
import json
import threading
import time

import pytest
import zenoh

from link.bus import (
    DriveCommand,
    DriveState,
    Edit,
    Truth,
    decode_drive_state,
    decode_edit_reply,
    decode_ping_reply,
    decode_truth,
    encode_drive_command,
    encode_edit,
    encode_ping_request,
)
from link.keys import Keys
from link.session import open_session
from omnilab.robot import Robot
from omnilab_app.launcher import ProcessGroup, wait_for


def _get(session: zenoh.Session, key: str, payload: bytes) -> bytes:
    for reply in session.get(key, payload=payload, timeout=5.0):
        ok = reply.ok
        if ok is not None:
            return ok.payload.to_bytes()
        err = reply.err
        raise AssertionError(err.payload.to_bytes() if err is not None else "no reply")
    raise AssertionError(f"no reply on {key}")


@pytest.mark.integration
@pytest.mark.timeout(60)
def test_world_process_drives_reports_and_pings_over_zenoh(
    processes: ProcessGroup, net_overrides: list[str], net_robot: Robot
) -> None:
    keys = Keys.of(net_robot.network)
    # This test plays IPC-1 over Zenoh's drive/cmd and drive/state (the shm bus has its own tests).
    overrides = [*net_overrides, "network.drive_bus=zenoh"]
    args = ["sim", *[arg for o in overrides for arg in ("--set", o)]]
    child = processes.start_omnilab("sim", args)
    session = open_session(net_robot.network, "ipc1")
    lock = threading.Lock()
    states: list[DriveState] = []
    truths: list[Truth] = []
    alive: list[str] = []

    def on_state(sample: zenoh.Sample) -> None:
        with lock:
            states.append(decode_drive_state(sample.payload.to_bytes()))

    def on_truth(sample: zenoh.Sample) -> None:
        with lock:
            truths.append(decode_truth(sample.payload.to_bytes()))

    def on_alive(sample: zenoh.Sample) -> None:
        alive.append(str(sample.key_expr))

    try:
        subs = [
            session.declare_subscriber(keys.drive_state, on_state),
            session.declare_subscriber(keys.sim_truth, on_truth),
            session.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True),
        ]
        assert wait_for(lambda: keys.alive("world") in alive, 20.0), child.tail()
        assert wait_for(lambda: len(states) > 50 and len(truths) > 2, 10.0), child.tail()
        with lock:
            first = states[-1]
        assert first.watchdog  # nothing commanded yet: amplifiers at zero
        assert first.counts == (0, 0, 0)

        # Drive forward (wheels 1 and 3 opposite, wheel 2 idle, as q' = A p' gives for +x):
        # duties renewed every 10 ms, well inside the 50 ms watchdog, for about 1 s.
        duties = (-0.3, 0.0, 0.3)
        for seq in range(1, 101):
            cmd = DriveCommand(seq=seq, t=time.monotonic(), duties=duties)
            session.put(keys.drive_cmd, encode_drive_command(cmd))
            time.sleep(0.01)
        with lock:
            last = states[-1]
            truth = truths[-1]
        assert not last.watchdog and last.cmd_seq > 50, (last, child.tail())
        # encoders counted the way the duties turn the wheels; currents flowed
        assert last.counts[0] < -1000 and last.counts[2] > 1000
        assert abs(last.counts[1]) < abs(last.counts[0]) / 10
        # the robot moved forward (+x) from the centre of the empty room, not sideways
        assert truth.x > 0.1 and abs(truth.y) < 0.05 and abs(truth.heading) < 0.05, truth
        # drive/state: one per 1 ms of world time (t steps by 1 ms per seq), nearly none lost on
        # loopback; truth at 50 Hz (20 ms of world time apart)
        with lock:
            recent = states[-300:]
            tr = truths[-10:]
        for x, y in itertools.pairwise(recent):
            assert y.t - x.t == pytest.approx(0.001 * (y.seq - x.seq), abs=1e-6)
        # most states arrive (under heavy load Zenoh may drop some: congestion control DROP)
        assert recent[-1].seq - recent[0].seq < 2 * len(recent)
        for a, b in itertools.pairwise(tr):
            assert (b.t - a.t) / 0.020 == pytest.approx(round((b.t - a.t) / 0.020), abs=1e-3)

        # commands stop: after the watchdog the amplifiers are zero and the robot stops
        assert wait_for(lambda: states[-1].watchdog, 2.0)
        time.sleep(1.0)
        with lock:
            rest = truths[-1]
        assert abs(rest.vx) < 0.01 and abs(rest.vy) < 0.01

        # a ping ahead sees the east wall (inner face x = 4, transducer 0 at x + 0.25)
        reading = decode_ping_reply(_get(session, keys.sonar_ping, encode_ping_request([0])))[0]
        expected = 4.0 - (rest.x + 0.25)
        assert reading.sensor == 0 and reading.range_m is not None
        assert reading.range_m == pytest.approx(expected, abs=0.03)
        assert reading.echo_s == pytest.approx(2 * reading.range_m / 343.0)
        group = decode_ping_reply(_get(session, keys.sonar_ping, encode_ping_request([0, 4])))
        assert [r.sensor for r in group] == [0, 4]
        assert group[1].range_m == pytest.approx(4.0 + rest.x - 0.25, abs=0.03)
        # a bad request is answered with an error, not a crash
        with pytest.raises(AssertionError, match="no sensor 9"):
            _get(session, keys.sonar_ping, b'{"sensor": 9}')

        # sim/edit: an obstacle 0.5 m ahead appears in the ping; sim/world lists it
        box = Edit(
            op="add",
            id="crate",
            shape="box",
            fields={"center_m": [rest.x + 0.25 + 0.5 + 0.2, rest.y], "size_m": [0.4, 0.4]},
        )
        assert decode_edit_reply(_get(session, keys.sim_edit, encode_edit(box))) == (True, "")
        near = decode_ping_reply(_get(session, keys.sonar_ping, encode_ping_request([0])))[0]
        assert near.range_m == pytest.approx(0.5, abs=0.03)
        geometry = json.loads(_get(session, keys.sim_world, b""))
        assert "crate" in [s["id"] for s in geometry["shapes"]]
        ok, error = decode_edit_reply(
            _get(session, keys.sim_edit, encode_edit(Edit(op="remove", id="ghost")))
        )
        assert not ok and "ghost" in error
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    assert processes.stop("sim") == 0, child.tail()
    assert "stopped:" in child.tail()
