"""The IPC-1 process: the Controller on the wall clock at 1 kHz, wired to Zenoh in a few lines.

Everything is built from the robot description: a Scheduler on the sleep-only WallClock
ticking every `rates.servo_period_s` (its thread alone at SCHED_FIFO where the system allows),
the serial endpoint (its receive task is the sensor-receive event task, run when the line's
receive interrupt sets its flag; the wire is polled at the start of that priority each tick, so
the interrupt runs on the tick thread: link/zenoh_wire.py), the drive bus, and the Controller's
tasks in the paper's priority order (executive.py lists them).

Threads: the scheduler (main thread) runs every task; the serial line's chunks wait in Zenoh's
own ring (no Python on its thread); Zenoh callbacks only store (drive/state:
one reference store) or queue (ipc1/cmd: validated, then queued for the next tick); on the
shared-memory drive bus (`network.drive_bus = "shm"`, the default) there is no drive callback at
all: the servo task reads and writes the segment itself. The command
queryable keeps the Query object: the reply is sent from the scheduler thread once the command
has been applied or refused, and the query is dropped (finalised) right after.
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
from collections.abc import Sequence
from types import FrameType
from typing import IO, Any

import zenoh

from ipc1_control.commands import CommandError, parse_command, refusal
from ipc1_control.executive import Recorder, build_ipc1, make_scheduler
from ipc1_control.flight import flight_reply
from ipc1_control.live import LiveSink
from ipc1_control.taps import Ipc1Taps
from link.bus import BusError, DriveCommand, DriveState, decode_drive_state, encode_drive_command
from link.keys import Keys
from link.session import close_all, open_session
from link.zenoh_wire import LinkControl, ZenohWire
from omnilab.robot import Robot
from omnilab.runtime import Tick, WallClock, try_realtime

REALTIME_PRIORITY = 50  # SCHED_FIFO of the servo tick thread (the world's is the same)


class _DriveCodec:
    """What both drive-bus transports share: the command counter and encoding, and the state's
    decoding, a bad payload counted and dropped (the last good state stays)."""

    def __init__(self) -> None:
        self._state: DriveState | None = None
        self.bad_states = 0
        self.seq = 0

    def _command(self, duties: Sequence[float], t_s: float) -> bytes:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return encode_drive_command(DriveCommand(self.seq, t_s, tuple(duties)))

    def _decoded(self, raw: bytes) -> DriveState | None:
        try:
            self._state = decode_drive_state(raw)
        except BusError:
            self.bad_states += 1
        return self._state


class ZenohDriveBus(_DriveCodec):
    """`drive/cmd` out, `drive/state` in (decoded lazily at the servo tick, once per sample)."""

    def __init__(self, session: zenoh.Session, keys: Keys):
        super().__init__()
        self._pub = session.declare_publisher(
            keys.drive_cmd, express=True, congestion_control=zenoh.CongestionControl.DROP
        )
        self._raw: bytes | None = None
        self._decoded_from: bytes | None = None

        def on_state(sample: zenoh.Sample) -> None:
            self._raw = sample.payload.to_bytes()  # the only work: store it

        self._sub = session.declare_subscriber(keys.drive_state, on_state)

    def send_duties(self, duties: Sequence[float], t_s: float) -> None:
        self._pub.put(self._command(duties, t_s))

    def latest_state(self) -> DriveState | None:
        raw = self._raw
        if raw is not None and raw is not self._decoded_from:
            self._decoded_from = raw
            return self._decoded(raw)
        return self._state

    def close(self) -> None:
        for thing in (self._sub, self._pub):
            with contextlib.suppress(zenoh.ZError):
                thing.undeclare()


class ShmDriveBus(_DriveCodec):
    """The drive bus in shared memory (link/shm_bus.py): world and IPC-1 on one machine.

    Read and written by the servo task itself: no callback, no thread, no network. The segment
    is the world's; until it appears (IPC-1 may start first) duties are dropped and counted, and
    `latest_state` keeps trying to open it every 100 ticks.
    """

    def __init__(self, robot: Robot):
        from link.shm_bus import ShmDriveUser, segment_path

        super().__init__()
        self._user = ShmDriveUser(segment_path(robot.network))

    @property
    def connected(self) -> bool:
        return self._user.connected

    @property
    def torn_reads(self) -> int:
        return self._user.torn_reads

    def send_duties(self, duties: Sequence[float], t_s: float) -> None:
        self._user.send_command(self._command(duties, t_s))

    def latest_state(self) -> DriveState | None:
        raw = self._user.latest_state()
        return self._state if raw is None else self._decoded(raw)

    def close(self) -> None:
        self._user.close()


def open_drive_bus(robot: Robot, session: zenoh.Session, keys: Keys) -> ShmDriveBus | ZenohDriveBus:
    """The drive bus `network.drive_bus` names: "shm" on one machine, "zenoh" across machines."""
    if robot.network.drive_bus == "shm":
        return ShmDriveBus(robot)
    return ZenohDriveBus(session, keys)


def run_ipc1(
    robot: Robot,
    *,
    duration_s: float | None = None,
    out: IO[str] | None = None,
    recorder: Recorder | None = None,
) -> dict[str, Any]:
    """Run IPC-1 until SIGINT/SIGTERM (or `duration_s`); return its final statistics.

    `recorder` is the hook for recordings (`record` commands and tasks, the report and events go
    to it); without one, `record` is refused with a reason.
    """
    stream = out or sys.stdout

    def say(text: str) -> None:
        print(f"[ipc1] {text}", file=stream, flush=True)

    keys = Keys.of(robot.network)
    clock = WallClock()
    sched = make_scheduler(
        robot,
        clock,
        on_error=lambda name, exc: say(f"task {name} failed: {type(exc).__name__}: {exc}"),
        phased=True,
    )

    def stop(_sig: int, _frame: FrameType | None) -> None:
        sched.stop()

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    say(try_realtime(REALTIME_PRIORITY))
    session = open_session(robot.network, "ipc1")
    closers: list[Any] = []
    try:
        # Polled by the sensor task each tick (no Python on Zenoh's thread); declares the
        # liveliness token alive/ipc1.
        wire = ZenohWire(session, keys, "ipc1", polled=True)
        closers.append(wire)
        drive = open_drive_bus(robot, session, keys)
        closers.append(drive)
        status_pub = session.declare_publisher(keys.ipc1_status)
        events_pub = session.declare_publisher(keys.ipc1_events)
        closers += [status_pub, events_pub]

        def publish_event(record: dict[str, Any]) -> None:
            events_pub.put(json.dumps(record))
            say(f"event {record['event']}: " + json.dumps(record))

        controller, endpoint = build_ipc1(
            robot,
            sched,
            clock,
            wire,
            drive,
            publish_status=lambda report: status_pub.put(json.dumps(report)),
            publish_event=publish_event,
            recorder=recorder,
        )
        endpoint.on_state_change = lambda state, reason: say(f"link {state}: {reason}")
        live = LiveSink(session, keys)  # ipc1/live/*: only while a viewer listens
        closers.append(live)
        Ipc1Taps(controller, live).install(sched, robot.rates.live_period_s, name="live")
        link = LinkControl(session, keys, endpoint)
        closers.append(link)

        def on_cmd(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""

            def reply(result: dict[str, Any]) -> None:
                try:
                    query.reply(keys.ipc1_cmd, json.dumps(result))
                finally:
                    query.drop()

            try:
                command = parse_command(payload, robot)
            except CommandError as exc:
                reply(refusal(exc.name, exc.reason))
                return
            except Exception as exc:  # a bug in validation must still answer, never hang a client
                reply(refusal("", f"internal error validating the request: {exc!r}"))
                return
            if command.name == "status":  # read-only: answered at once from the last report
                reply({"ok": True, "cmd": "status", "status": controller.last_report})
                return
            if command.name == "blackbox":  # read-only, and large (~50 ms to encode): on the
                # offload worker, neither in the tick nor in the Zenoh thread that delivers the
                # serial line's bytes
                record = controller.last_flight

                def answer() -> None:
                    try:
                        query.reply(keys.ipc1_cmd, flight_reply(record))
                    finally:
                        query.drop()

                sched.offload.post("blackbox-reply", answer)
                return
            controller.submit(command, reply)

        closers.append(session.declare_queryable(keys.ipc1_cmd, on_cmd))

        def link_stats(_tick: Tick) -> None:
            data = link.snapshot()
            sched.offload.post("link-stats", lambda: link.send(data))

        sched.add_periodic(
            "link-stats", robot.rates.report_period_s, link_stats, priority=9, offset_ticks=1
        )

        say(
            f"robot '{robot.name}' id {robot.network.robot_id} on {robot.network.ipc1}: "
            f"servo {1 / robot.rates.servo_period_s:.0f} Hz, kinematics every "
            f"{robot.rates.ticks(robot.rates.kinematics_period_s)} ticks, controller "
            f"'{robot.servo.controller}', drive bus {robot.network.drive_bus}"
        )
        # The task language's parser is built now, before the real-time loop: built by the first
        # `start` (0.3 s of lark) in a Zenoh thread that shares the GIL with the FIFO tick, the
        # command's reply came after the client's timeout.
        from missions import parse_mission

        parse_mission("", "<warm-up>", robot)
        sched.run(
            duration_s=duration_s,
            realtime_priority=REALTIME_PRIORITY,
            offload_thread=True,
            trace_as="ipc1",
        )
        final = {
            **sched.stats.summary(),
            "drive_states": controller.drive_states,
            "bad_drive_states": drive.bad_states,
            "drive_bus": robot.network.drive_bus,
            "drive_losses": controller.drive_losses,  # holds on a quiet drive bus
            "drive_torn_reads": getattr(drive, "torn_reads", 0),
            "mode": controller.system.mode.value,
        }
        say("stopped: " + json.dumps(final))
        return final
    finally:
        close_all(closers, session)
        for s, handler in old.items():
            signal.signal(s, handler)
