"""`omnilab run --virtual`: world, IPC-2 and IPC-1 in one process on one virtual clock.

Each host is built by the same function its process uses, on its own `Scheduler`, with Zenoh
replaced by in-memory ports, so the run is the real code's; nothing reads the wall clock except
the run's own `wall_s`, so a seed gives one recording.
The hand-overs, the order within each virtual millisecond and the latencies: docs/VIRTUAL.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ipc1_control.commands import CommandError, parse_command
from ipc1_control.executive import build_ipc1, make_scheduler
from ipc2_sonar.core import DirectPinger, build_ipc2
from link.bus import DriveCommand, DriveState
from link.faults import LinkFaults, parse_link_faults
from link.line import memory_line
from missions.mission import Mission
from omnilab.errors import RunFailed, UsageError
from omnilab.geometry import Pose2D
from omnilab.recording import Recorder
from omnilab.robot import Robot
from omnilab.runtime import Scheduler, Tick, VirtualClock
from omnilab_app.summary import (
    RunSummary,
    ending_failure,
    failure_result,
    make_summary,
    print_summary,
)
from sim.process import WorldCore, build_world, make_world_scheduler
from sim.worldfile import World

RECORD_PERIOD_S = 0.01  # odometry, plan and truth into the recording (what `run --record` does)
BOOT_MAX_S = 2.0  # longest wait for the first scans before the mission starts anyway [s]
MAX_SCHEDULE_CYCLE = 10_000  # base ticks: beyond it one list and a test per task, as before
DEFAULT_TIMEOUT_S = 300.0  # simulated seconds before a run that has not finished fails


def new_recorder(metadata: dict[str, str]) -> Recorder:
    """IPC-1's recorder for a virtual run. Its writer thread must never drop a record (that
    would make the file depend on the machine's speed), and a virtual run outpaces it, so the
    queue is unbounded: memory is what a long recorded run costs instead."""
    return Recorder(metadata=metadata, max_queue=1 << 62)


class MemoryDriveBus:
    """IPC-1's drive bus in memory: `DriveCommand` and `DriveState` objects, no bytes, no Zenoh.

    The objects carry what the wire would: duties and currents rounded to float32 (the f32
    fields of link/bus.py), counts, sequence numbers, times and the watchdog flag exact, so
    the run is the one the encoded payloads gave, bit for bit, without an encode and a decode
    on each side every millisecond. `send_duties` leaves the newest command where the world's
    physics task takes it (`command`); `publish_state` is the world's `drive/state` put.
    """

    def __init__(self) -> None:
        self.command: DriveCommand | None = None
        self._state: DriveState | None = None
        self._f32: dict[int, struct.Struct] = {}
        self.bad_states = 0  # as the Zenoh bus's counter: nothing here can be malformed
        self.seq = 0

    def _round_f32(self, values: Sequence[float]) -> tuple[float, ...]:
        """The values as float32 round-trips, as packed into and unpacked from a payload."""
        n = len(values)
        codec = self._f32.get(n)
        if codec is None:
            codec = self._f32[n] = struct.Struct(f"<{n}f")
        return codec.unpack(codec.pack(*values))

    def send_duties(self, duties: Sequence[float], t_s: float) -> None:
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        self.command = DriveCommand(self.seq, t_s, self._round_f32(duties))

    def publish_state(self, state: DriveState) -> None:
        self._state = DriveState(
            state.seq,
            state.cmd_seq,
            state.t,
            state.counts,
            self._round_f32(state.currents_a),
            state.watchdog,
        )

    def latest_state(self) -> DriveState | None:
        return self._state

    def exchange(self, core: WorldCore) -> None:
        """The world's physics tick: the newest command object in, the state object out."""
        self.publish_state(core.tick_command(self.command))


def _seeds(seed: int | None) -> tuple[int, int, int]:
    """Independent seeds for the sonar noise and the two endpoints, from the run's one seed."""
    a, b, c = np.random.SeedSequence(seed or 0).generate_state(3, dtype=np.uint64)
    return int(a) >> 1, int(b), int(c)


class VirtualRun:
    """World + IPC-2 + IPC-1 on one VirtualClock; `step()` is one millisecond of all three.

    Build it, optionally `start_mission`, then `run()` (or `step()` yourself in tests). The
    hosts are reachable as attributes (`world`, `sonar`, `controller`, the endpoints) to look
    at, never to drive from outside their tasks.
    """

    def __init__(
        self,
        robot: Robot,
        world: World,
        *,
        seed: int | None = None,
        faults: LinkFaults | str | None = None,
        scan_mode: str = "auto",
        recorder: Recorder | None = None,
        set_start_pose: bool = True,
    ):
        if isinstance(faults, str):
            faults = parse_link_faults(faults, source="--faults")
        self.faults = faults or LinkFaults()
        self.seed = seed
        sonar_seed, ipc2_seed, ipc1_seed = _seeds(seed)
        if seed is not None:
            # A real world process takes its noise seed from the world file; here one --seed
            # drives the sonar noise too, so runs that differ only in seed differ in noise.
            world = dataclasses.replace(
                world, sonar=dataclasses.replace(world.sonar, seed=sonar_seed)
            )
        self.robot = robot
        self.world_file = world
        if recorder is None:  # IPC-1 always has one, as its process does: record tasks work
            recorder = new_recorder({"mode": "virtual", "seed": str(seed)})
        self.recorder = recorder
        self.clock = VirtualClock()
        self.dt_s = robot.rates.servo_period_s
        clock = self.clock
        timer = clock.now  # task costs on the virtual clock: reports stay deterministic

        # -- the three hosts, each from its one build, on in-memory ports ----------------------
        self.world_sched = make_world_scheduler(robot, clock, timer=timer)
        self.drive = MemoryDriveBus()
        self.world = build_world(robot, world, self.world_sched, self.drive)
        core = self.world
        wire2, wire1 = memory_line()  # the serial line

        def ping(sensor: int, _t_s: float) -> float | None:
            with core.lock:  # as the sonar/ping queryable: one consistent world per ping
                echo = core.sonar.ping(sensor, core.plant.t)
            core.counters.pings += 1
            return echo

        self.ipc2_sched = Scheduler(clock, robot.rates.servo_period_s, timer=timer)
        self.pinger = DirectPinger(ping)
        self.sonar, self.ipc2_link = build_ipc2(
            robot, self.ipc2_sched, clock, wire2, self.pinger, scan_mode=scan_mode, seed=ipc2_seed
        )
        self.task_errors: list[str] = []
        self.ipc1_sched = make_scheduler(
            robot,
            clock,
            timer=timer,
            on_error=lambda name, exc: self.task_errors.append(
                f"task {name} failed: {type(exc).__name__}: {exc}"
            ),
        )
        self.events: list[dict[str, Any]] = []
        self.controller, self.ipc1_link = build_ipc1(
            robot,
            self.ipc1_sched,
            clock,
            wire1,
            self.drive,
            seed=ipc1_seed,
            publish_event=self.events.append,
            recorder=recorder,
        )

        # The run's observer (what `omnilab run` records from outside the hosts): called from
        # `step` every RECORD_PERIOD_S while recording; no scheduler of its own, it costs a tick.
        self._record_every = robot.rates.ticks(RECORD_PERIOD_S)

        for ep in (self.ipc1_link, self.ipc2_link):
            ep.set_faults(self.faults)  # applied at the first tick: cut times count from t = 0
        if set_start_pose:
            s = world.start
            # The operator puts the robot down where the world file says and sets the odometer
            # there, so odometer and truth share the world frame (a task's `pose` overrides).
            self.controller.set_pose(Pose2D(s.x_m, s.y_m, math.radians(s.heading_deg)))
        self.ticks = 0
        self._wall0: float | None = None  # wall clock at the first step (for wall_s only)
        # One loop for the three hosts (`step`), when they share the base tick.
        self._hosts = (self.world_sched, self.ipc2_sched, self.ipc1_sched)
        self._one_tick = all(s.tick_s == self.world_sched.tick_s for s in self._hosts)
        self._loop: list[list[tuple[Any, Scheduler, Callable[[], float] | None]]] | None = None
        self._task_lists: list[list[Any]] = []
        self._task_count = 0
        self._t0: float | None = None
        self._replies: list[dict[str, Any]] = []

    # -- recording ------------------------------------------------------------------------------
    def _record_truth(self, t: float) -> None:
        """/truth every 10 ms, as `omnilab run --record` takes it from `sim/truth`."""
        rec = self.recorder
        tr = self.world.plant.truth()
        rec.write(
            "truth",
            t,
            {
                "t": t,
                "x": tr.x,
                "y": tr.y,
                "heading": tr.heading,
                "vx": tr.vx,
                "vy": tr.vy,
                "omega": tr.omega,
                "t_world": tr.t,
            },
        )

    def record_world(self) -> None:
        """The world's geometry once, at the start (as `omnilab run` asks `sim/world`)."""
        rec = self.recorder
        if rec is not None and rec.active:
            t = self.clock.now()
            rec.write("world", t, {"t": t, **json.loads(self.world.world_payload())})

    # -- driving the run ------------------------------------------------------------------------
    def command(self, name: str, **args: Any) -> None:
        """Hand IPC-1 an operator command as `ipc1/cmd` would; its reply lands in `replies`."""
        command = parse_command(json.dumps({"cmd": name, **args}).encode(), self.robot)
        self.controller.submit(command, self._replies.append)

    @property
    def replies(self) -> list[dict[str, Any]]:
        return self._replies

    def restart_world_events(self) -> None:
        """The world file's timed events count from now, as `omnilab run` asks before a mission."""
        from link.bus import Edit, decode_edit_reply, encode_edit

        ok, error = decode_edit_reply(self.world.handle_edit(encode_edit(Edit("restart_events"))))
        if not ok:
            raise RunFailed(f"the world refused to restart its events: {error}")

    def start_mission(self, mission: Mission | Path | str) -> None:
        """Start a mission (a parsed Mission, a task file, or task text) through `start`."""
        if isinstance(mission, Mission):
            from ipc1_control.commands import Command

            self.controller.submit(
                Command("start", {"text": "<mission>"}, mission), self._replies.append
            )
            return
        try:
            if isinstance(mission, Path):
                self.command("start", file=str(mission))
            else:
                self.command("start", text=mission)
        except CommandError as exc:
            raise UsageError(exc.reason) from None

    def boot(self, max_s: float = BOOT_MAX_S) -> bool:
        """Step until IPC-1 sees the line up and a reading of every transducer (True), or `max_s`.

        A real `omnilab run` starts the mission once the three processes are up, by which time
        scans are flowing; starting at t = 0 would only give a "cannot see" pause first.
        """
        c = self.controller
        for _ in range(round(max_s / self.dt_s)):
            if c.sensor.link.up and all(math.isfinite(r.t_s) for r in c.sensor.readings):
                return True
            self.step()
        return False

    def _one_loop(self) -> list[list[tuple[Any, Scheduler, Callable[[], float] | None]]]:
        """Every host's tasks, world then IPC-2 then IPC-1, each host's in its priority order:
        what the three `Scheduler.step`s run in a millisecond, in that order (with a sparse
        task's `next_due`, which a sparse scheduler asks before running it). One list per
        phase of the schedule's cycle (the lcm of the periodic tasks' `every`): a task every
        200 ticks is looked at in one tick of 200, not tested and passed over in the others."""
        self._task_lists = [s._tasks for s in self._hosts]
        self._task_count = sum(map(len, self._task_lists))
        entries = [
            (task, sched, getattr(task, "next_due", None))
            for sched in self._hosts
            for task in sched._tasks
        ]
        cycle = math.lcm(*(t.every for t, _, _ in entries if t.flag is None))
        if cycle > MAX_SCHEDULE_CYCLE:
            cycle = 1  # one list, every periodic task tested each tick (as step() still does)
        return [
            [
                e
                for e in entries
                if e[0].flag is not None or (phase - e[0].offset) % e[0].every == 0 or cycle == 1
            ]
            for phase in range(cycle)
        ]

    def step(self) -> None:
        """One virtual millisecond: world, IPC-2, IPC-1, observer (see the module docstring).

        One loop runs the three hosts' tasks (`_one_loop`) with one `Tick`, instead of three
        `Scheduler.step`s: each task sees the tick, runs and is counted as its own scheduler
        would, and each scheduler counts the tick with the lateness and busy time a virtual
        clock gives (both 0: the clock does not move within a tick; task costs on it are 0,
        so `worst_s` stays 0 as the scheduler's own timer would leave it).
        """
        if self._wall0 is None:
            self._wall0 = time.perf_counter()
        hosts = self._hosts
        if self._t0 is None:
            self._t0 = hosts[0].deadline(0)  # the time line starts now, for every host
            for sched in hosts[1:]:
                sched.deadline(0)
        index = self.ticks
        if not self._one_tick:  # hosts on different base ticks: each its own scheduler
            for sched in hosts:
                sched.step()
        else:
            if self._loop is None or sum(map(len, self._task_lists)) != self._task_count:
                self._loop = self._one_loop()
            tick_s = hosts[0].tick_s  # every host's (`_one_tick`)
            deadline = self._t0 + index * tick_s
            self.clock.sleep_until(deadline)
            tick = Tick(index=index, t=deadline, period_s=tick_s)
            loop = self._loop
            for task, sched, next_due in loop[index % len(loop)]:
                flag = task.flag
                if flag is not None:
                    if not flag.take():
                        continue
                elif (task.every != 1 and (index - task.offset) % task.every != 0) or (
                    next_due is not None and next_due() > deadline + 1e-9
                ):
                    continue
                try:
                    task.fn(tick)
                except Exception as exc:  # as Scheduler: a task never takes its host down
                    task.errors += 1
                    sched.stats.task_errors += 1
                    if sched.on_error is not None:
                        sched.on_error(task.name, exc)
                task.runs += 1
            for sched in hosts:
                sched._tick = index + 1
                sched.stats.record(0.0, 0.0)
        if index % self._record_every == 0 and self.recorder.active:
            self._record_truth(self.clock.now())
        self.ticks = index + 1

    @property
    def t(self) -> float:
        return self.clock.now()

    def run(
        self,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        until: Callable[[VirtualRun], bool] | None = None,
        linger_s: float = 0.0,
    ) -> RunSummary:
        """Step until the mission is over (or `until(self)`, or `timeout_s` simulated seconds)."""
        max_ticks = round(timeout_s / self.dt_s)
        mission = self.controller.mission
        started = False
        reason = ""
        while self.ticks < max_ticks:
            self.step()
            running = mission.running
            started = started or mission.mission is not None
            if until is not None and until(self):
                reason = "stopped by the caller"
                break
            if started and not running:
                break
            if not started and self._replies and not self._replies[-1].get("ok", True):
                break  # the start was refused
        else:
            reason = f"timeout: not finished after {timeout_s:g} s (simulated)"
        for _ in range(round(linger_s / self.dt_s)):
            self.step()
        return self.summary(reason)

    @property
    def wall_s(self) -> float:
        """Wall-clock seconds since the first step."""
        return 0.0 if self._wall0 is None else time.perf_counter() - self._wall0

    def summary(self, reason: str = "") -> RunSummary:
        """The run's summary now; `reason` overrides the outcome's own (timeout, caller)."""
        wall_s = self.wall_s
        c = self.controller
        status = c.mission.status()
        completed = status["state"] == "done" and not reason
        if not reason:
            refused = [r for r in self._replies if not r.get("ok", True)]
            ending = ending_failure(self.events)
            if refused:
                reason = f"IPC-1 refused the mission: {refused[-1].get('reason')}"
            elif completed:
                reason = "mission completed"
            elif ending is not None:
                reason = failure_result(ending)
            else:
                reason = f"mission {status['state']}: {status['message'] or status['state']}"
        pose = c.system.pose
        tr = self.world.plant.truth()
        t_start = next((float(e["t"]) for e in self.events if e["event"] == "mission_start"), None)
        simulated_s = self.ticks * self.dt_s
        return make_summary(
            completed=completed,
            result=reason,
            task_file=str(c.mission.mission.source if c.mission.mission else ""),
            duration_s=None if t_start is None else self.clock.now() - t_start,
            odometer=(pose.x_m, pose.y_m, pose.heading_rad),
            truth=(tr.x, tr.y, tr.heading),
            distance_m=c.odometer.distance_m,
            events=self.events,
            mission_replans=c.mission.replans,
            link_stats={
                "ipc1": self.ipc1_link.stats.to_dict(),
                "ipc2": self.ipc2_link.stats.to_dict(),
            },
            virtual=True,
            simulated_s=simulated_s,
            wall_s=wall_s,
            speedup=simulated_s / wall_s if wall_s > 0 else math.inf,
            seed=self.seed,
            faults="" if self.faults == LinkFaults() else self.faults.text(),
        )


def run_virtual(
    robot: Robot,
    world: World,
    mission: Mission | Path | str,
    *,
    seed: int | None = None,
    faults: LinkFaults | str | None = None,
    record: str | Path | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    scan_mode: str = "auto",
    metadata: dict[str, str] | None = None,
    flight_dir: Path | None = None,
) -> RunSummary:
    """Run `mission` on the virtual clock; optionally record it to `record` (MCAP), and leave
    an e-stop's flight record in `flight_dir` (blackbox.json and .png, as a real run does).

    The recording has the channels of a real run (/report, /events, /sonar, /odometry, /plan,
    /truth, /world, the /link and Foxglove mirrors); the file's metadata carries the wall-clock
    facts (when, how long), everything else depends only on the inputs and `seed`.
    """
    meta = {
        "mode": "virtual",
        "seed": str(seed),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),  # wall clock
        **(metadata or {}),
    }
    recorder = new_recorder(meta)
    run = VirtualRun(robot, world, seed=seed, faults=faults, scan_mode=scan_mode, recorder=recorder)
    try:
        if record is not None:
            recorder.start(Path(record))
            run.record_world()
        run.boot()
        run.restart_world_events()
        run.start_mission(mission)
        summary = run.run(timeout_s=timeout_s)
    finally:
        recorder.stop()  # also finishes a recording a task started and did not stop
        recorder.wait_closed(60.0)
    if record is not None:
        summary.record = str(record)
    summary.recording_dropped = recorder.dropped
    flight = run.controller.last_flight
    if flight_dir is not None and flight is not None:  # as a real run leaves it (commands/run.py)
        from omnilab_app.analysis import write_flight

        json_path, _ = write_flight(flight.to_dict(), flight_dir, "blackbox")
        summary.blackbox = str(json_path)
    return summary


def run_cli(args: Any, robot: Robot, faults: LinkFaults | None) -> int:
    """`omnilab run TASKFILE --virtual`: the same options, summary, files and exit codes as the
    real run (commands/run.py), with --timeout in simulated seconds; exit 0 done, RunFailed (1)
    otherwise. The summary table gets one more line: the speed-up over real time."""
    from sim.worldfile import load_world

    world = load_world(args.world)
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("run-%Y%m%d-%H%M%S")).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    record = Path(args.record).resolve() if args.record else None
    summary = run_virtual(
        robot,
        world,
        Path(args.taskfile).resolve(),
        seed=args.seed,
        faults=faults,
        record=record,
        timeout_s=args.timeout,
        metadata={"source": "omnilab run --virtual", "task": str(args.taskfile)},
        flight_dir=run_dir,
    )
    summary.run_dir = str(run_dir)
    (run_dir / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
    print_summary(summary)
    if not summary.completed:
        raise RunFailed(summary.result)
    return 0
