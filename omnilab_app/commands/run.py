"""`omnilab run TASKFILE`: a mission without the console, with an exit status a script can use.

Checks everything it was given first (robot, world, task file, fault profile: exit 2 naming the
problem, before any process starts), then starts the world, IPC-2 and IPC-1 as processes on free
loopback ports under their own robot id (so it runs beside a running platform), each logging to
RUN_DIR/<name>.log, and waits for their liveliness tokens, IPC-1's first report and the serial
line. It sets IPC-1's odometer to the world's true start pose (as an operator would), applies
`--faults`, starts the mission through `ipc1/cmd` and waits for it to end: mission_done is
success (exit 0); task_failed, mission_aborted, e-stop, a child that dies or `--timeout` is a
failure (exit 1). Every child is stopped in a `finally`, and armed with PR_SET_PDEATHSIG, so none
outlives this process even if it is SIGKILLed. The summary (rich table; RUN_DIR/summary.json)
gives duration, final odometer and true pose and their difference, distance, pauses, replans,
e-stops and both ends' link statistics.

`--record FILE`: IPC-1 records its channels (record command) while this process records the
world's `/truth` (10 ms: the world is started with rates.truth_period_s = 0.01) and `/world`;
the two files are merged into FILE at the end. An IPC-1 without a recorder is not fatal: this
process then records `/report` and `/events` too and derives `/odometry`, `/sonar` and `/link`
from the 200 ms reports (said on stderr).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from types import FrameType
from typing import Any

from link.report import Ipc1Report
from omnilab.errors import RunFailed, UsageError
from omnilab_app.cli import add_robot_options
from omnilab_app.summary import (
    FAIL_EVENTS,
    RunSummary,
    ending_failure,
    failure_result,
    make_summary,
    print_summary,
)

ORDER = ("world", "ipc2", "ipc1")
COMMAND = {"world": "sim", "ipc2": "ipc2", "ipc1": "ipc1"}
RECORD_TRUTH_PERIOD_S = 0.01


def configure(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument("taskfile", metavar="TASKFILE", help="the mission (docs/TASKS.md)")
    parser.add_argument("--world", metavar="FILE", default=None, help="world file or name")
    parser.add_argument("--record", metavar="FILE", default=None, help="record to this MCAP file")
    parser.add_argument(
        "--faults",
        metavar="PROFILE",
        default=None,
        help='serial-line fault profile, e.g. "ber=1e-4,drop=0.05" (docs/LINK.md)',
    )
    parser.add_argument(
        "--seed", metavar="N", type=int, default=None, help="seed of the fault injector"
    )
    parser.add_argument(
        "--timeout",
        metavar="S",
        type=float,
        default=600.0,
        help="fail if the mission has not ended after S seconds (default 600)",
    )
    parser.add_argument(
        "--start-timeout",
        metavar="S",
        type=float,
        default=60.0,
        help="wait this long for the processes to come up (default 60: a loaded machine is slow "
        "to import and connect)",
    )
    parser.add_argument(
        "--run-dir", metavar="DIR", default=None, help="logs folder (default runs/run-<time>/)"
    )
    parser.add_argument(
        "--virtual",
        action="store_true",
        help="all three hosts in this process on the virtual clock: deterministic, faster "
        "than real time; --timeout in simulated seconds (omnilab_app/virtual.py)",
    )


# -- checking the input (exit 2) ----------------------------------------------------------------


def _check_inputs(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    """(robot, mission, faults) or a UsageError naming what is wrong; nothing started yet."""
    from link.faults import parse_link_faults
    from missions import load_mission
    from omnilab.robot import load_robot
    from omnilab_app.launcher import loopback_overrides

    if args.timeout <= 0 or not math.isfinite(args.timeout):
        raise UsageError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    load_robot(args.robot, args.overrides)  # the user's description, as given
    net = loopback_overrides(robot_id=f"run-{os.getpid()}")
    args.net_overrides = net
    robot = load_robot(args.robot, [*args.overrides, *net])
    task = Path(args.taskfile)
    if not task.is_file():
        raise UsageError(f"task file {task} does not exist")
    mission = load_mission(task, robot)
    if not mission.tasks:
        raise UsageError(f"{task}: the mission has no tasks")
    if args.world:
        from sim.worldfile import load_world

        load_world(args.world)
    faults = None
    if args.faults is not None:
        faults = parse_link_faults(args.faults, source="--faults")
        if args.seed is not None:
            faults = replace(
                faults,
                up=faults.up if faults.up.seed is not None else replace(faults.up, seed=args.seed),
                down=faults.down
                if faults.down.seed is not None
                else replace(faults.down, seed=args.seed + 1),
            )
    if args.record:
        from missions.builtin import RecordStart

        target = Path(args.record)
        if target.exists() and target.is_dir():
            raise UsageError(f"--record {target}: is a directory")
        own = next((t for t in mission.walk() if isinstance(t, RecordStart)), None)
        if own is not None:  # IPC-1 records one file at a time: the task would fail mid-run
            raise UsageError(
                f"--record: the task file records itself ({own.source}:{own.line}: "
                f"{own.statement}); drop --record or the record tasks"
            )
    return robot, mission, faults


def child_args(name: str, args: argparse.Namespace) -> list[str]:
    out = [COMMAND[name]]
    if args.robot:
        out += ["--robot", str(Path(args.robot).resolve())]
    for ov in [*args.overrides, *args.net_overrides]:
        out += ["--set", ov]
    if name == "world":
        if args.world:
            world = Path(args.world)
            out += ["--world", str(world.resolve()) if world.exists() else args.world]
        if args.record:
            out += ["--set", f"rates.truth_period_s={RECORD_TRUTH_PERIOD_S}"]
    return out


# -- the run ------------------------------------------------------------------------------------


class Run:
    """The live state of one headless run: children, Zenoh, what was seen."""

    def __init__(self, args: argparse.Namespace, robot: Any, run_dir: Path):
        from omnilab_app.launcher import ProcessGroup

        self.args = args
        self.robot = robot
        self.run_dir = run_dir
        self.group = ProcessGroup(run_dir, die_with_parent=True)
        self.events: list[dict[str, Any]] = []
        self.truth: dict[str, Any] | None = None
        self.session: Any = None
        self.client: Any = None
        self.recorder: Any = None
        self.ipc1_records = False
        self._subs: list[Any] = []
        self._lock = threading.Lock()

    def say(self, text: str) -> None:
        print(f"omnilab run: {text}", file=sys.stderr, flush=True)

    def check_children(self) -> None:
        for name, child in self.group.children.items():
            if not child.alive():
                raise RunFailed(
                    f"{name} exited with code {child.popen.returncode}; "
                    f"end of {child.log_path}:\n{child.tail(15)}"
                )

    def start_processes(self) -> None:
        # All children first, before this process has any other thread (preexec_fn and fork).
        for name in ORDER:
            self.group.start_omnilab(name, child_args(name, self.args))

    def connect(self) -> None:
        from link.client import Ipc1Client
        from link.keys import Keys
        from link.session import open_session

        self.keys = Keys.of(self.robot.network)
        self.session = open_session(self.robot.network, "console")
        self.client = Ipc1Client(self.session, self.keys, on_event=self._on_event)
        self._subs.append(self.session.declare_subscriber(self.keys.sim_truth, self._on_truth))

    def _on_event(self, event: dict[str, Any]) -> None:
        with self._lock:
            self.events.append(event)
        rec = self.recorder
        if rec is not None and not self.ipc1_records:
            rec.write("events", float(event.get("t", time.monotonic())), event)

    def _on_truth(self, sample: Any) -> None:
        from link.bus import BusError, decode_truth

        try:
            truth = decode_truth(sample.payload.to_bytes())
        except BusError:
            return
        from omnilab.recording import truth_record

        t = time.monotonic()  # IPC-1's clock (CLOCK_MONOTONIC), see docs/RECORDING.md
        record = truth_record(t, dataclasses.asdict(truth))  # (compiled: no vars())
        self.truth = record
        rec = self.recorder
        if rec is not None:
            rec.write("truth", t, record)

    def _on_status(self, sample: Any) -> None:
        from omnilab.recording import sonar_from_report

        try:
            report = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        rec = self.recorder
        if rec is None or self.ipc1_records or not isinstance(report, dict):
            return
        t = float(report.get("t", time.monotonic()))
        rec.write("report", t, report)
        pose = report.get("pose")
        if isinstance(pose, dict):
            rec.write("odometry", t, {"t": t, **pose})
        sonar = sonar_from_report(t, report)
        if sonar is not None:
            rec.write("sonar", t, sonar)

    def wait_alive(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for name in ORDER:
            while True:
                self.check_children()
                replies = list(self.session.liveliness().get(self.keys.alive(name), timeout=0.3))
                if any(r.ok is not None for r in replies):
                    break
                if time.monotonic() > deadline:
                    child = self.group.children[name]
                    raise RunFailed(
                        f"{name} did not come up within {timeout_s:g} s; "
                        f"end of {child.log_path}:\n{child.tail(15)}"
                    )
                time.sleep(0.05)
        # IPC-1 reporting, driving (world states arriving), the line up, the truth arriving.
        while True:
            self.check_children()
            report = self.client.report()
            drive = report.executive.get("drive_states", 0) if report else 0
            up = report is not None and report.link.up
            if up and drive and self.truth is not None:
                return
            if time.monotonic() > deadline:
                raise RunFailed(
                    f"the platform did not get ready within {timeout_s:g} s (IPC-1 report "
                    f"{'seen' if report else 'not seen'}, link "
                    f"{'up' if up else 'down'}, drive states "
                    f"{drive}, truth {'seen' if self.truth else 'not seen'}); logs in "
                    f"{self.run_dir}"
                )
            time.sleep(0.05)

    def apply_faults(self, faults: Any) -> None:
        """Send the profile and wait (briefly) until both hosts report it."""
        from link.zenoh_wire import put_faults, query_stats

        want = {"ipc1": faults.down.text(), "ipc2": faults.up.text()}
        deadline = time.monotonic() + 3.0
        put_faults(self.session, self.keys, faults)
        while time.monotonic() < deadline:
            stats = query_stats(self.session, self.keys, timeout_s=0.3)
            have = {role: str(stats.get(role, {}).get("profile", "")) for role in want}
            if all(have[r] == want[r] for r in want):
                return
            time.sleep(0.1)
            put_faults(self.session, self.keys, faults)  # a put can race a late subscriber
        self.say(f"warning: could not confirm the fault profile on both hosts ({want})")

    def restart_world_events(self) -> None:
        """Have the world file's timed events count from the mission's start, not the world's.

        The processes take seconds to come up; an obstacle scripted at 3 s must appear 3 s into
        the mission, as in a virtual run.
        """
        from link.bus import Edit, decode_edit_reply, encode_edit

        for reply in self.session.get(
            self.keys.sim_edit, payload=encode_edit(Edit("restart_events")), timeout=5.0
        ):
            if reply.ok is not None:
                ok, error = decode_edit_reply(reply.ok.payload.to_bytes())
                if ok:
                    return
                raise RunFailed(f"the world refused to restart its events: {error}")
        raise RunFailed("the world did not answer sim/edit (restart_events) within 5 s")

    def start_recording(self, target: Path) -> None:
        from omnilab.recording import Recorder

        self.recorder = Recorder(metadata={"source": "omnilab run", "task": self.args.taskfile})
        self.recorder.start(self.run_dir / "world.mcap")
        for reply in self.session.get(self.keys.sim_world, timeout=2.0):
            if reply.ok is not None:
                with contextlib.suppress(ValueError):
                    world = json.loads(reply.ok.payload.to_bytes())
                    self.recorder.write("world", time.monotonic(), world)
        answer = self.client.record_start(str(self.run_dir / "ipc1.mcap"))
        self.ipc1_records = bool(answer.get("ok"))
        if not self.ipc1_records:
            self.say(
                f"IPC-1 does not record ({answer.get('reason')}); recording its 200 ms reports "
                "here instead: /odometry, /sonar and /link at report rate, no /plan"
            )
            self._subs.append(
                self.session.declare_subscriber(self.keys.ipc1_status, self._on_status)
            )

    def finish_recording(self, target: Path) -> None:
        from omnilab.recording import channels_of, merge_recordings

        inputs = [self.run_dir / "world.mcap"]
        if self.ipc1_records:
            self.client.record_stop()
            ipc1_file = self.run_dir / "ipc1.mcap"
            deadline = time.monotonic() + 10.0
            while True:
                try:
                    channels_of(ipc1_file)
                    inputs.append(ipc1_file)
                    break
                except UsageError:
                    if time.monotonic() > deadline:
                        self.say(f"IPC-1's recording {ipc1_file} did not finish; left out")
                        break
                    time.sleep(0.1)
        if self.recorder is not None:
            self.recorder.close(10.0)
        n = merge_recordings(inputs, target)
        self.say(f"recorded {n} messages to {target}")

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.undeclare()
        if self.client is not None:
            self.client.close()
        if self.recorder is not None:
            self.recorder.close(5.0)
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
        self.group.close(timeout_s=5.0)


def wait_mission(run: Run, timeout_s: float) -> tuple[bool, str, Ipc1Report | None]:
    """Until the mission ends: (completed, why, the final report)."""
    deadline = time.monotonic() + timeout_s
    seen = 0
    while True:
        run.check_children()
        with run._lock:
            new = run.events[seen:]
            seen = len(run.events)
        for i, event in enumerate(new):
            kind = event.get("event")
            if kind == "mission_done":
                return True, "mission completed", _final_report(run, event)
            if kind in FAIL_EVENTS:
                event = _worst_failure(run, seen - len(new) + i)
                return False, failure_result(event), _final_report(run, event)
        report = run.client.report()
        state = report.mission.state if report else None
        if report and state in ("done", "failed", "aborted"):
            # The report can come before the event that ended the mission (two keys): give the
            # events a moment, then name the end as the events would (omnilab_app/summary.py).
            time.sleep(0.3)
            with run._lock:
                ending = ending_failure(run.events[seen:])
            if state == "done":
                return True, "mission completed", report
            if ending is not None:
                return False, failure_result(ending), report
            return False, f"mission {state}: {report.mission.message or state}", report
        if time.monotonic() > deadline:
            return False, f"timeout: the mission did not end within {timeout_s:g} s", report
        time.sleep(0.05)


def _worst_failure(run: Run, first: int, settle_s: float = 0.3) -> dict[str, Any]:
    """The failure to report (`ending_failure`) among the events from index `first` on, after
    `settle_s` for the e-stop that announces itself after the abort it causes."""
    time.sleep(settle_s)
    with run._lock:
        tail = run.events[first:]
    return dict(ending_failure(tail) or tail[0])


def _final_report(run: Run, event: dict[str, Any]) -> Ipc1Report | None:
    """The first report after the ending event (at most 1 s), so the pose is the final one."""
    t_end = float(event.get("t", 0.0))
    deadline = time.monotonic() + 1.0
    report = run.client.report()
    while (report is None or report.t <= t_end) and time.monotonic() < deadline:
        time.sleep(0.02)
        report = run.client.report()
    return report


def keep_flight(run: Run) -> str | None:
    """After an e-stop, IPC-1's flight record of it as RUN_DIR/blackbox.json (and .png), before
    the hosts stop and it is gone; the JSON's path, or None (no e-stop, or no record)."""
    with run._lock:
        estopped = any(e.get("event") == "estop" for e in run.events)
    if not estopped:
        return None
    reply = run.client.blackbox()
    if not reply.get("ok"):
        run.say(f"no flight record of the e-stop: {reply.get('reason', 'no reason given')}")
        return None
    from omnilab_app.analysis import write_flight

    json_path, _ = write_flight(reply["record"], run.run_dir, "blackbox")
    return str(json_path)


def summarize(
    run: Run, completed: bool, why: str, report: Ipc1Report | None, t_start: float | None
) -> RunSummary:
    from link.zenoh_wire import query_stats

    with run._lock:
        events = list(run.events)
    report = report or Ipc1Report()  # no report at all: NaN poses, nothing counted
    truth = run.truth or {}
    pose = report.pose
    return make_summary(
        completed=completed,
        result=why,
        task_file=str(run.args.taskfile),
        duration_s=report.t - t_start if t_start is not None else None,
        odometer=(pose.x, pose.y, pose.heading),
        truth=(
            float(truth.get("x", math.nan)),
            float(truth.get("y", math.nan)),
            float(truth.get("heading", math.nan)),
        ),
        distance_m=report.odometer.distance_m,
        events=events,
        mission_replans=report.mission.replans,
        link_stats=query_stats(run.session, run.keys, timeout_s=0.5),
        run_dir=str(run.run_dir),
        record=str(Path(run.args.record).resolve()) if run.args.record else None,
        faults=run.args.faults or "",
    )


def run(args: argparse.Namespace) -> int:
    robot, _mission, faults = _check_inputs(args)
    if args.virtual:
        from omnilab_app.virtual import run_cli

        return run_cli(args, robot, faults)
    run_dir = Path(args.run_dir or Path("runs") / time.strftime("run-%Y%m%d-%H%M%S")).resolve()
    record = Path(args.record).resolve() if args.record else None
    state = Run(args, robot, run_dir)

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        raise KeyboardInterrupt  # unwinds through the finally: every child is stopped

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        state.say(f"logs in {run_dir}")
        state.start_processes()
        state.connect()
        state.wait_alive(args.start_timeout)
        if faults is not None:
            state.apply_faults(faults)
        truth = state.truth or {}
        reply = state.client.set_pose(truth["x"], truth["y"], truth["heading"])
        if not reply.get("ok"):
            raise RunFailed(f"could not set IPC-1's odometer to the start pose: {reply['reason']}")
        if record is not None:
            state.start_recording(record)
        state.restart_world_events()
        answer = state.client.start_file(str(Path(args.taskfile).resolve()))
        if not answer.get("ok"):
            raise RunFailed(f"IPC-1 refused the mission: {answer.get('reason')}")
        t_start = next(
            (float(e["t"]) for e in list(state.events) if e.get("event") == "mission_start"), None
        )
        completed, why, report = wait_mission(state, args.timeout)
        if t_start is None:
            t_start = next(
                (float(e["t"]) for e in list(state.events) if e.get("event") == "mission_start"),
                None,
            )
        if not completed:
            state.client.abort()  # a timed-out mission must not keep driving while we stop
        flight = None if completed else keep_flight(state)
        if record is not None:
            state.finish_recording(record)
        summary = summarize(state, completed, why, report, t_start)
        summary.blackbox = flight
        (run_dir / "summary.json").write_text(json.dumps(summary.to_dict(), indent=2) + "\n")
        print_summary(summary)
        if not completed:
            raise RunFailed(why)
        return 0
    finally:
        state.close()
        for s, handler in old.items():
            signal.signal(s, handler)
