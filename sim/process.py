"""The world process: the plant on the wall clock at 1 kHz, wired to Zenoh in a few lines.

Threads: the physics runs in the scheduler (main) thread; Zenoh callbacks run on Zenoh's threads.
The drive/cmd callback only stores the latest payload (one reference store, no work); the
physics task decodes it at the next tick. A sonar/ping query is only queued by its callback and
answered off the tick by the offload worker, in a gap between two physics steps; sim/world and
sim/edit take the plant's lock briefly, so nobody sees a world half-stepped.
The watchdog counts in world time: a command not renewed within amplifier.watchdog_s zeroes the
amplifiers, like the hardware watchdog of a PWM amplifier.

The drive bus is a `WorldDriveBus`, chosen by `network.drive_bus`: shared memory
(`link/shm_bus.py`, read and written by the physics task itself, no thread, no network) when IPC-1
shares the machine, or Zenoh's `drive/cmd` / `drive/state` when it does not. Either way the physics
task takes the newest command, steps, and publishes the state; `WorldCore` never knows which.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from types import FrameType
from typing import Any, Protocol

from link.bus import (
    BusError,
    DriveCommand,
    DriveState,
    PingReading,
    decode_drive_command,
    decode_edit,
    decode_ping_request,
    encode_drive_state,
    encode_edit_reply,
    encode_ping_reply,
    encode_truth,
)
from link.keys import Keys
from omnilab.errors import ConfigError
from omnilab.robot import Robot
from omnilab.runtime import Clock, Scheduler, Tick, WallClock, try_realtime
from omnilab.schema import load
from sim.plant import Plant
from sim.sonar import SonarModel
from sim.worldfile import Box, Circle, Wall, World

REALTIME_PRIORITY = 50  # SCHED_FIFO of the physics tick thread (IPC-1's servo: the same)

_SHAPES: dict[str, type[Wall] | type[Box] | type[Circle]] = {
    "wall": Wall,
    "box": Box,
    "circle": Circle,
}


@dataclass
class Counters:
    """What went wrong, counted instead of raised (fail safe inside the loop)."""

    bad_commands: int = 0
    wrong_wheel_count: int = 0
    watchdog_trips: int = 0
    bad_pings: int = 0
    bad_edits: int = 0
    pings: int = 0
    edits: int = 0


class WorldCore:
    """Plant + sonar + watchdog + command/edit handling, without any Zenoh (testable, reusable)."""

    def __init__(self, robot: Robot, world: World):
        self.robot = robot
        self.world = world
        self.plant = Plant(robot, world)
        self.sonar = SonarModel(self.plant, robot.sonar, world.sonar)
        self.lock = threading.Lock()
        self.counters = Counters()
        self.latest_cmd: bytes | None = None  # written by the Zenoh callback only
        self._applied: bytes | None = None
        self._applied_cmd: DriveCommand | None = None  # tick_command's last object
        self._cmd_t = -math.inf  # world time the applied command was first seen [s]
        self.cmd_seq = 0
        self.state_seq = 0
        self.watchdog = True  # no command yet: amplifiers at zero
        self.period_s = robot.rates.physics_period_s
        self.watchdog_s = robot.amplifier.watchdog_s

    def _take_command(self) -> None:
        raw = self.latest_cmd
        if raw is not None and raw is not self._applied:
            self._applied = raw
            try:
                cmd = decode_drive_command(raw)
            except BusError:
                self.counters.bad_commands += 1
                return
            self._apply_command(cmd)
        self._watch_command()

    def _apply_command(self, cmd: DriveCommand) -> None:
        if len(cmd.duties) != self.plant.n:
            self.counters.wrong_wheel_count += 1
            return
        self.plant.set_duties(cmd.duties)
        self.cmd_seq = cmd.seq
        self._cmd_t = self.plant.t

    def _watch_command(self) -> None:
        expired = self.plant.t - self._cmd_t > self.watchdog_s + 1e-9
        if expired:
            if not self.watchdog:
                self.counters.watchdog_trips += 1
            self.plant.set_duties((0.0,) * self.plant.n)
        self.watchdog = expired

    def tick(self) -> bytes:
        """One physics period: command (or watchdog zero), step, and the drive/state payload."""
        with self.lock:
            self._take_command()
            self.plant.step(self.period_s)
            self.state_seq = (self.state_seq + 1) & 0xFFFFFFFF
            state = self.plant.drive_state(self.state_seq, self.cmd_seq, self.watchdog)
        return encode_drive_state(state)

    def tick_command(self, cmd: DriveCommand | None) -> DriveState:
        """`tick` with the drive bus handed over as objects, for a bus inside one process.

        `cmd` is the newest command (None before the first); a new object is applied as `tick`
        applies a new payload (a non-finite duty counted and dropped as the decoder drops it),
        with the same watchdog. No encode or decode: the virtual run's bus costs nothing per
        tick; `tick()` stays for the buses that carry bytes.
        """
        with self.lock:
            if cmd is not None and cmd is not self._applied_cmd:
                self._applied_cmd = cmd
                if all(map(math.isfinite, cmd.duties)):
                    self._apply_command(cmd)
                else:
                    self.counters.bad_commands += 1
            self._watch_command()
            self.plant.step(self.period_s)
            self.state_seq = (self.state_seq + 1) & 0xFFFFFFFF
            return self.plant.drive_state(self.state_seq, self.cmd_seq, self.watchdog)

    def truth_payload(self) -> bytes:
        with self.lock:
            truth = self.plant.truth()
        return encode_truth(truth)

    def world_payload(self) -> bytes:
        with self.lock:
            geometry = self.plant.geometry()
        return json.dumps(geometry).encode()

    def handle_ping(self, payload: bytes) -> tuple[bool, bytes]:
        """(ok, reply payload) for a sonar/ping request."""
        try:
            request = decode_ping_request(payload, self.sonar.n)
        except BusError as exc:
            self.counters.bad_pings += 1
            return False, json.dumps({"error": str(exc)}).encode()
        readings: list[PingReading] = []
        with self.lock:
            t = self.plant.t
            for s in request.sensors:
                echo = self.sonar.ping(s, t)
                readings.append(PingReading(s, t, echo, self.sonar.echo_to_range_m(echo)))
        self.counters.pings += len(readings)
        return True, encode_ping_reply(readings, single=request.single)

    def handle_edit(self, payload: bytes) -> bytes:
        """Apply an edit at once (under the lock); the reply says ok or why not."""
        try:
            self._edit(payload)
        except (BusError, ConfigError, KeyError, TypeError, ValueError) as exc:
            self.counters.bad_edits += 1
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else str(exc)
            return encode_edit_reply(False, str(message))
        self.counters.edits += 1
        return encode_edit_reply(True)

    def _edit(self, payload: bytes) -> None:
        edit = decode_edit(payload)
        fields: dict[str, Any] = dict(edit.fields or {})
        if edit.op == "add":
            cls = _SHAPES.get(edit.shape)
            if cls is None:
                raise BusError(f"edit: 'shape' must be one of {', '.join(_SHAPES)}")
            shape = load(cls, {"id": edit.id, **fields}, source="sim/edit")
            with self.lock:
                self.plant.add(shape)
        elif edit.op == "remove":
            with self.lock:
                self.plant.remove(edit.id)
        elif edit.op == "move":
            to = fields.get("to_m")
            angle = fields.get("angle_deg")
            if not (isinstance(to, list) and len(to) == 2 and all(_num(v) for v in to)):
                raise BusError("edit: 'move' needs to_m = [x, y]")
            if angle is not None and not _num(angle):
                raise BusError("edit: angle_deg must be a number")
            with self.lock:
                self.plant.move(edit.id, to, angle)
        elif edit.op == "push":
            jx, jy, jw = (fields.get(k, 0.0) for k in ("jx_n_s", "jy_n_s", "j_omega_n_m_s"))
            if not all(_num(v) for v in (jx, jy, jw)):
                raise BusError("edit: push needs numbers jx_n_s, jy_n_s, j_omega_n_m_s")
            with self.lock:
                self.plant.push(float(jx), float(jy), float(jw))
        elif edit.op == "restart_events":
            with self.lock:
                self.plant.restart_events()
        else:  # place
            x, y, h = (fields.get(k, 0.0) for k in ("x_m", "y_m", "heading_deg"))
            if not all(_num(v) for v in (x, y, h)):
                raise BusError("edit: place needs numbers x_m, y_m, heading_deg")
            with self.lock:
                self.plant.place(float(x), float(y), math.radians(float(h)))


def _num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class WorldDrivePort(Protocol):
    """The drive bus as the world's physics task uses it: one exchange a tick."""

    def exchange(self, core: WorldCore) -> None:
        """The newest command in (or the watchdog's zero), one physics step, its state out."""
        ...


class WorldDriveBus(WorldDrivePort, Protocol):
    """A drive bus that carries payloads (shm, Zenoh): the newest command in, its state out."""

    name: str  # "shm" or "zenoh", as in network.drive_bus

    def latest_command(self) -> bytes | None:
        """The newest drive/cmd payload since the last call, or None (never blocks)."""
        ...

    def publish_state(self, payload: bytes) -> None:
        """Hand this tick's drive/state payload to IPC-1 (never blocks)."""
        ...

    @property
    def torn_reads(self) -> int:
        """Reads that found the writer mid-sample every retry (shm only; 0 on Zenoh)."""
        ...

    def close(self) -> None: ...


def exchange_payloads(bus: WorldDriveBus, core: WorldCore) -> None:
    """One physics tick over a payload bus: a new drive/cmd payload applied, drive/state out."""
    raw = bus.latest_command()
    if raw is not None:
        core.latest_cmd = raw
    bus.publish_state(core.tick())


class ShmWorldDriveBus:
    """The world's end of the shared-memory drive bus: owns (creates, unlinks) the segment."""

    name = "shm"

    def exchange(self, core: WorldCore) -> None:
        # A method, not `exchange = exchange_payloads`: compiled (omnilab.kernels), a module
        # function in a class body does not bind as a method.
        exchange_payloads(self, core)

    def __init__(self, robot: Robot):
        from link.shm_bus import ShmDriveOwner, segment_path

        self._owner = ShmDriveOwner(segment_path(robot.network))
        self.path = self._owner.path
        self.reinitialised = self._owner.reinitialised
        self.swept = self._owner.swept  # killed runs' segments removed on the way in
        self.latest_command = self._owner.latest_command  # bound: no extra call per tick
        self.publish_state = self._owner.publish_state

    @property
    def torn_reads(self) -> int:
        return self._owner.torn_reads

    def close(self) -> None:
        self._owner.close()


class ZenohWorldDriveBus:
    """`drive/cmd` in (the callback only stores the payload), `drive/state` out."""

    name = "zenoh"

    def exchange(self, core: WorldCore) -> None:  # a method, as ShmWorldDriveBus's
        exchange_payloads(self, core)

    def __init__(self, session: Any, keys: Keys):
        import zenoh

        self._latest: bytes | None = None
        self._taken: bytes | None = None
        self._pub = session.declare_publisher(
            keys.drive_state, express=True, congestion_control=zenoh.CongestionControl.DROP
        )

        def on_cmd(sample: zenoh.Sample) -> None:
            self._latest = sample.payload.to_bytes()  # the only work: store it

        self._sub = session.declare_subscriber(keys.drive_cmd, on_cmd)
        self.torn_reads = 0

    def latest_command(self) -> bytes | None:
        raw = self._latest
        if raw is None or raw is self._taken:
            return None
        self._taken = raw
        return raw

    def publish_state(self, payload: bytes) -> None:
        self._pub.put(payload)

    def close(self) -> None:
        import zenoh

        for thing in (self._sub, self._pub):
            with contextlib.suppress(zenoh.ZError):
                thing.undeclare()


def open_world_drive_bus(robot: Robot, session: Any, keys: Keys) -> WorldDriveBus:
    """The drive bus `network.drive_bus` names (the robot description validated the choice)."""
    if robot.network.drive_bus == "shm":
        return ShmWorldDriveBus(robot)
    return ZenohWorldDriveBus(session, keys)


PRIO_PHYSICS = 0  # the plant steps first in each tick: everything else sees it stepped


def make_world_scheduler(
    robot: Robot,
    clock: Clock,
    *,
    timer: Callable[[], float] = time.perf_counter,
    phased: bool = False,
) -> Scheduler:
    """The world's scheduler, for the process and the virtual run. The world is the hardware:
    it must not lose time after a stall of its process, or the robot falls behind its
    controller's plan and the servo pushes it hard (false overloads); it steps the missed ticks
    back to back (about 80 us each) for up to half a second. `phased`: its steps at
    `rates.world_phase_s` of the machine's clock (the process, beside IPC-1's)."""
    return Scheduler(
        clock,
        robot.rates.physics_period_s,
        max_catchup_ticks=round(0.5 / robot.rates.physics_period_s),
        timer=timer,
        phase_s=robot.rates.world_phase_s if phased else None,
    )


def build_world(robot: Robot, world: World, sched: Scheduler, drive: WorldDrivePort) -> WorldCore:
    """The world on the scheduler it is given, its physics exchanging with `drive` every
    physics period: the one build for the process (shm or Zenoh bus) and the virtual run (an
    in-memory bus of objects)."""
    core = WorldCore(robot, world)

    def physics(_tick: Tick) -> None:
        drive.exchange(core)

    sched.add_periodic("physics", robot.rates.physics_period_s, physics, priority=PRIO_PHYSICS)
    return core


def status_stages(
    sched: Scheduler, ticks: dict[str, Any], data: dict[str, Any], put: Callable[[str], object]
) -> Iterator[None]:
    """The world's status off the tick, in two stages that each fit a gap between ticks
    (omnilab.runtime.Offload): the scheduler's percentiles, then the JSON and the put. (A
    generator at module level: compiled, one nested in `run_world` failed at every call.)"""
    data["scheduler"] = sched.stats.summary(ticks)
    yield
    put(json.dumps(data))


def run_world(
    robot: Robot,
    world: World,
    *,
    duration_s: float | None = None,
    clock: Clock | None = None,
    log: Any = None,
) -> dict[str, Any]:
    """Run the world process until SIGINT/SIGTERM (or duration_s); return its final statistics."""
    import zenoh  # only the process needs Zenoh

    from link.session import close_all, open_session

    out = log or sys.stdout

    def say(text: str) -> None:
        print(f"[world] {text}", file=out, flush=True)

    keys = Keys.of(robot.network)
    say(try_realtime(REALTIME_PRIORITY))
    sched = make_world_scheduler(robot, clock or WallClock(), phased=clock is None)

    def stop(_sig: int, _frame: FrameType | None) -> None:
        sched.stop()

    # Installed before Zenoh opens, so a SIGTERM at any moment still closes the session cleanly.
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    session = open_session(robot.network, "world")
    declared: list[Any] = []
    try:
        # Pings are answered by the world's offload worker, begun only in a gap of the physics
        # tick's sleep (`Offload`) and between two physics steps (the plant's lock). Casting a
        # cone of rays takes 300-500 us from cold caches: in a Zenoh thread it would hold the
        # lock and the GIL whenever a query came, however near the tick's wake; in the tick
        # itself (as it was) it ran 2-3 ms after each IPC-2 firing, just when IPC-2 paces onto
        # the line the frame of the window that firing closed and IPC-1 receives it: three
        # real-time ticks on two cores, and IPC-2's waited (105 of its 145 ticks more than
        # 150 us late in a 30 s trace). On the worker, of normal priority, the other hosts'
        # real-time ticks preempt it.
        pings: deque[zenoh.Query] = deque()

        def on_ping(query: zenoh.Query) -> None:
            pings.append(query)  # the only work: queue it
            ping_flag.set()

        def serve_pings(_tick: Tick) -> None:
            sched.offload.post("sonar-pings", answer_pings)

        def answer_pings() -> None:
            while pings:
                query = pings.popleft()
                try:
                    ok, reply = core.handle_ping(query.payload.to_bytes() if query.payload else b"")
                    if ok:
                        query.reply(keys.sonar_ping, reply)
                    else:
                        query.reply_err(reply)
                except zenoh.ZError:
                    core.counters.bad_pings += 1  # the querier is gone: nothing to answer
                finally:
                    query.drop()

        def on_world(query: zenoh.Query) -> None:
            query.reply(keys.sim_world, core.world_payload())

        def on_edit(query: zenoh.Query) -> None:
            query.reply(
                keys.sim_edit, core.handle_edit(query.payload.to_bytes() if query.payload else b"")
            )

        drive = open_world_drive_bus(robot, session, keys)
        declared.append(drive)
        core = build_world(robot, world, sched, drive)
        if isinstance(drive, ShmWorldDriveBus):
            if drive.reinitialised:
                say(f"drive bus segment {drive.path} from an earlier run {drive.reinitialised}")
            if drive.swept:
                say(f"removed {len(drive.swept)} drive bus segment(s) of killed worlds")
        truth_pub = session.declare_publisher(keys.sim_truth)
        status_pub = session.declare_publisher(keys.sim_status)
        declared += [truth_pub, status_pub]
        declared.append(session.declare_queryable(keys.sonar_ping, on_ping))
        declared.append(session.declare_queryable(keys.sim_world, on_world))
        declared.append(session.declare_queryable(keys.sim_edit, on_edit))
        token = session.liveliness().declare_token(keys.alive("world"))
        declared.append(token)

        def truth(_tick: Tick) -> None:
            truth_pub.put(core.truth_payload())

        def sim_status(_tick: Tick) -> None:
            t_s, counters = core.plant.t, asdict(core.counters)
            ticks = sched.stats.counters()  # this tick's counts: they agree with each other

            data: dict[str, Any] = {
                "t": t_s,
                "counters": counters,
                "drive_bus": drive.name,
                "drive_torn_reads": drive.torn_reads,
            }
            sched.offload.post(
                "sim-status", lambda: status_stages(sched, ticks, data, status_pub.put)
            )

        def status(_tick: Tick) -> None:
            s = sched.stats.summary()
            say(
                f"t={core.plant.t:.1f} s late p99 {s['late_p99_s'] * 1e6:.0f} us, "
                f"overruns {s['overruns']}, watchdog {'on' if core.watchdog else 'off'}"
            )

        ping_flag = sched.add_event("sonar-pings", serve_pings, priority=1)
        sched.add_periodic("truth", robot.rates.truth_period_s, truth, priority=1)
        sched.add_periodic("sim-status", 1.0, sim_status, priority=8, offset_ticks=2)
        sched.add_periodic("status", 10.0, status, priority=9, offset_ticks=1)

        say(
            f"world '{world.name}' robot '{robot.name}' id {robot.network.robot_id} "
            f"on {robot.network.world}, {1 / robot.rates.physics_period_s:.0f} Hz, "
            f"{core.plant.substeps} substeps, drive bus {drive.name}"
        )
        sched.run(
            duration_s=duration_s,
            realtime_priority=REALTIME_PRIORITY,
            offload_thread=True,
            trace_as="world",
        )
        stats: dict[str, Any] = {
            "world_time_s": core.plant.t,
            **sched.stats.summary(),
            **asdict(core.counters),
        }
        say("stopped: " + json.dumps(stats))
        return stats
    finally:
        close_all(declared, session)
        for sig, handler in old.items():
            signal.signal(sig, handler)
