"""The shared-memory drive bus (link/shm_bus.py): in one process and across two real processes."""

from __future__ import annotations

import multiprocessing as mp
import os
import struct
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from link import shm_bus
from link.bus import (
    DriveCommand,
    DriveState,
    decode_drive_command,
    decode_drive_state,
    encode_drive_command,
    encode_drive_state,
)
from link.shm_bus import ShmDriveOwner, ShmDriveUser, segment_name, segment_path
from omnilab.robot import Network, Robot


@pytest.fixture
def seg_path(tmp_path: Path) -> Iterator[Path]:
    """A segment path of its own per test (tmp_path, so parallel runs never share one)."""
    path = tmp_path / "omnilab-test-drive"
    yield path
    path.unlink(missing_ok=True)


def _state(seq: int, counts: tuple[int, ...] = (1, -2, 3)) -> bytes:
    return encode_drive_state(
        DriveState(seq=seq, cmd_seq=seq, t=seq * 1e-3, counts=counts, currents_a=(0.5, 0.0, -0.5))
    )


def _cmd(seq: int, duty: float = 0.25) -> bytes:
    return encode_drive_command(DriveCommand(seq=seq, t=seq * 1e-3, duties=(duty, -duty, 0.0)))


def test_segment_name_is_unique_per_robot_and_world_endpoint() -> None:
    a = Network(robot_id="omni1", world="tcp/127.0.0.1:17447")
    b = Network(robot_id="omni1", world="tcp/127.0.0.1:17448")
    c = Network(robot_id="omni2", world="tcp/127.0.0.1:17447")
    names = {segment_name(n) for n in (a, b, c)}
    assert len(names) == 3  # same id on other ports, or another id on the same port: distinct
    assert segment_name(a).startswith("omnilab-omni1-") and segment_name(a).endswith("-drive")
    assert segment_name(a) == segment_name(Network(robot_id="omni1", world="tcp/127.0.0.1:17447"))
    assert segment_path(a).name == segment_name(a)


def test_both_directions_carry_the_existing_payloads(seg_path: Path) -> None:
    owner = ShmDriveOwner(seg_path)
    user = ShmDriveUser(seg_path)
    try:
        assert user.connected and owner.reinitialised == ""
        assert owner.latest_command() is None and user.latest_state() is None  # nothing yet
        user.send_command(_cmd(1))
        owner.publish_state(_state(1))
        assert decode_drive_command(owner.latest_command() or b"").duties == (0.25, -0.25, 0.0)
        assert decode_drive_state(user.latest_state() or b"").counts == (1, -2, 3)
        # Read once, a sample is not new again: each side sees each sample at most once.
        assert owner.latest_command() is None and user.latest_state() is None
        # Two writes between reads: the reader gets the LATEST, not a queue.
        owner.publish_state(_state(2, (10, 20, 30)))
        owner.publish_state(_state(3, (11, 21, 31)))
        assert decode_drive_state(user.latest_state() or b"").counts == (11, 21, 31)
    finally:
        user.close()
        owner.close()
    assert not seg_path.exists()  # the owner unlinks it when the world stops


def test_a_read_during_a_write_reports_no_new_sample(seg_path: Path) -> None:
    owner = ShmDriveOwner(seg_path)
    user = ShmDriveUser(seg_path)
    try:
        owner.publish_state(_state(1))
        # Freeze the writer mid-write: the slot's seq is odd, so no copy may be trusted.
        with open(seg_path, "r+b") as f:
            f.seek(shm_bus.STATE_SLOT)
            seq = struct.unpack("<Q", f.read(8))[0]
            f.seek(shm_bus.STATE_SLOT)
            f.write(struct.pack("<Q", seq + 1))
        assert user.latest_state() is None
        assert user.torn_reads == 1  # one read, READ_RETRIES attempts, counted once
        owner.publish_state(_state(2))  # the writer continues from its own even counter
        assert decode_drive_state(user.latest_state() or b"").seq == 2
    finally:
        user.close()
        owner.close()


def test_user_before_owner_opens_it_when_it_appears(seg_path: Path) -> None:
    user = ShmDriveUser(seg_path, retry_every=5)
    try:
        assert not user.connected
        user.send_command(_cmd(1))
        assert user.dropped_writes == 1  # nowhere to write: counted and dropped
        owner = ShmDriveOwner(seg_path)
        try:
            # The 5th read without a sample tries to open again (reads 1..4 do not look).
            for _ in range(4):
                assert user.latest_state() is None
            assert not user.connected
            assert user.latest_state() is None
            assert user.connected and user.opens == 1
            owner.publish_state(_state(7))
            assert decode_drive_state(user.latest_state() or b"").seq == 7
        finally:
            owner.close()
    finally:
        user.close()


def test_a_killed_worlds_segment_is_taken_over_in_place(seg_path: Path) -> None:
    killed = ShmDriveOwner(seg_path)
    user = ShmDriveUser(seg_path, retry_every=3)
    killed.publish_state(_state(1))
    assert user.latest_state() is not None
    # The world is killed: no close(), the file stays. A new world starts on the same name.
    owner = ShmDriveOwner(seg_path)
    try:
        assert owner.reinitialised == "in place"
        # The user never reopened: the mapping it has is the same file, so samples keep coming.
        owner.publish_state(_state(2))
        assert decode_drive_state(user.latest_state() or b"").seq == 2
        assert user.opens == 1
        # The killed run's last command is no news to the new world.
        assert owner.latest_command() is None
    finally:
        user.close()
        owner.close()
        killed._seg.close()  # what the kernel does for a killed process


def test_a_foreign_file_is_replaced_and_a_restarted_world_found_again(seg_path: Path) -> None:
    seg_path.write_bytes(b"not a drive segment")
    owner = ShmDriveOwner(seg_path)
    assert owner.reinitialised == "replaced"
    user = ShmDriveUser(seg_path, retry_every=3)
    try:
        assert user.connected
        owner.close()  # clean stop: marked closed, unlinked
        second = ShmDriveOwner(seg_path)  # a new world: a new file under the same name
        try:
            assert second.reinitialised == ""
            # The user notices within retry_every quiet reads that its segment was closed and
            # maps the new one; the reads before that see nothing new.
            assert [user.latest_state() for _ in range(3)] == [None, None, None]
            assert user.opens == 2
            second.publish_state(_state(5))
            assert decode_drive_state(user.latest_state() or b"").seq == 5
        finally:
            second.close()
    finally:
        user.close()
        owner.close()  # twice is harmless, and never unlinks the successor's file


def _world_child(path: str, n: int, ready: mp.synchronize.Event) -> None:
    """A stand-in world: owns the segment and answers each command with a state that echoes it."""
    owner = ShmDriveOwner(Path(path))
    ready.set()
    deadline = time.monotonic() + 20.0
    answered = 0  # the highest command seq answered (a resent command is answered again)
    try:
        while answered < n and time.monotonic() < deadline:
            raw = owner.latest_command()
            if raw is None:
                time.sleep(0.0002)  # a test loop, not a task: the runtime is not involved
                continue
            cmd = decode_drive_command(raw)
            counts = tuple(round(d * 1000) for d in cmd.duties)
            owner.publish_state(
                encode_drive_state(
                    DriveState(cmd.seq, cmd.seq, cmd.t, counts, currents_a=(0.0,) * len(counts))
                )
            )
            answered = max(answered, cmd.seq)
        # Linger until the parent took the last answer, then close (unlink) like a stopping world.
        time.sleep(0.2)
    finally:
        owner.close()


def test_two_processes_exchange_commands_and_states(seg_path: Path) -> None:
    ctx = mp.get_context("spawn")  # a fresh interpreter, as the world process is
    ready = ctx.Event()
    n = 200
    child = ctx.Process(target=_world_child, args=(str(seg_path), n, ready), daemon=True)
    child.start()
    user = ShmDriveUser(seg_path, retry_every=1)
    try:
        assert ready.wait(30.0), "the world child did not start"
        echoed: dict[int, tuple[int, ...]] = {}
        deadline = time.monotonic() + 20.0
        seq, idle = 1, 0
        user.send_command(_cmd(seq, 0.001 * seq))
        while len(echoed) < n and time.monotonic() < deadline:
            raw = user.latest_state()
            if raw is None:
                idle += 1
                if idle % 100 == 0:  # dropped before the segment was mapped: send it again
                    user.send_command(_cmd(seq, 0.001 * seq))
                time.sleep(0.0002)
                continue
            st = decode_drive_state(raw)
            echoed[st.cmd_seq] = st.counts
            if st.cmd_seq == seq:
                seq += 1
                user.send_command(_cmd(seq, 0.001 * seq))
        assert len(echoed) >= n
        # Every answer is whole: counts = round(1000 * duty) of the command it answers, duties
        # (0.001 k, -0.001 k, 0) -> (k, -k, 0); a torn copy would mix two samples.
        for k, counts in echoed.items():
            assert counts == (k, -k, 0), (k, counts)
        child.join(10.0)
        assert child.exitcode == 0
        assert not seg_path.exists()  # the child (owner) unlinked it on its way out
    finally:
        user.close()
        if child.is_alive():
            child.kill()
            child.join(5.0)


def _writer_child(path: str, ready: mp.synchronize.Event, stop: mp.synchronize.Event) -> None:
    """Writes states as fast as it can, each a consistent triple (k, 2k, 3k)."""
    owner = ShmDriveOwner(Path(path))
    ready.set()
    k = 0
    deadline = time.monotonic() + 20.0
    try:
        while not stop.is_set() and time.monotonic() < deadline:
            k += 1
            owner.publish_state(_state(k & 0xFFFFFFFF, (k, 2 * k, 3 * k)))
    finally:
        owner.close()


def test_a_reader_racing_a_fast_writer_never_sees_a_torn_sample(seg_path: Path) -> None:
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    child = ctx.Process(target=_writer_child, args=(str(seg_path), ready, stop), daemon=True)
    child.start()
    try:
        assert ready.wait(30.0)
        user = ShmDriveUser(seg_path)
        try:
            good = 0
            deadline = time.monotonic() + 20.0
            while good < 2000 and time.monotonic() < deadline:
                raw = user.latest_state()
                if raw is None:
                    continue
                c = decode_drive_state(raw).counts  # a torn copy would not even decode, or:
                assert c == (c[0], 2 * c[0], 3 * c[0])
                good += 1
            assert good >= 2000
        finally:
            user.close()
    finally:
        stop.set()
        child.join(10.0)
        if child.is_alive():
            child.kill()
            child.join(5.0)
    assert child.exitcode == 0
    assert not os.path.exists(seg_path)


def test_the_world_and_ipc1_ends_carry_worldcore_payloads(net_robot: Robot) -> None:
    """sim.process.ShmWorldDriveBus and ipc1_control.host.ShmDriveBus on one segment."""
    from ipc1_control.host import ShmDriveBus
    from sim.process import ShmWorldDriveBus, WorldCore
    from sim.worldfile import World

    world = ShmWorldDriveBus(net_robot)  # a free world port: a segment name of its own
    ipc1 = ShmDriveBus(net_robot)
    core = WorldCore(net_robot, World(name="test"))
    try:
        assert world.path == segment_path(net_robot.network) and ipc1.connected
        ipc1.send_duties([0.5, 0.0, -0.5], 0.001)
        raw = world.latest_command()
        assert raw is not None and world.latest_command() is None  # taken once
        core.latest_cmd = raw
        world.publish_state(core.tick())
        state = ipc1.latest_state()
        # The command applied in this step is IPC-1's first (seq 1), and the amplifiers are on.
        assert state is not None and state.cmd_seq == 1 and not state.watchdog
        assert state.seq == 1 and state.t == pytest.approx(net_robot.rates.physics_period_s)
    finally:
        ipc1.close()
        world.close()
    assert not world.path.exists()


def test_a_starting_world_sweeps_segments_of_dead_worlds_only(tmp_path: Path) -> None:
    dead = tmp_path / "omnilab-x-00000000-drive"
    live = tmp_path / "omnilab-y-11111111-drive"
    foreign = tmp_path / "omnilab-z-22222222-drive"
    # A segment left by a killed world: our layout, owner pid that no longer exists. Spawned and
    # reaped here, so its pid is known to be dead.
    running = ShmDriveOwner(live)  # this process: alive
    child = mp.get_context("spawn").Process(target=os.getpid)
    child.start()
    child.join(30.0)
    killed = ShmDriveOwner(dead)
    killed._seg.close()  # no close(): the file stays, as after SIGKILL
    with open(dead, "r+b") as f:
        f.seek(16)
        f.write(struct.pack("<I", child.pid))
    foreign.write_bytes(b"x" * 600)  # not our layout: never touched
    try:
        owner = ShmDriveOwner(tmp_path / "omnilab-w-33333333-drive")
        try:
            assert owner.swept == [dead]
            assert not dead.exists() and live.exists() and foreign.exists()
        finally:
            owner.close()
    finally:
        running.close()
