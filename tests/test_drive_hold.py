"""IPC-1 noticing a quiet drive bus: the hold, the events, the paused mission, the clean return.

The last tests run the real processes (world, IPC-2, IPC-1 on free loopback ports): a mission on
the Zenoh drive bus, and a world stopped with SIGSTOP for 0.3 s under a jog on the shm bus.

In-process (tests/ipc1_harness.Rig: the Controller and the world's Plant on one virtual clock,
1 ms ticks). The drive bus here can go quiet: while quiet it keeps returning the last state it
delivered (what the shm and Zenoh buses do when nothing new arrives), duties still reach the plant.
With servo_period_s = 1 ms and amplifier.drive_timeout_s = 20 ms the hold begins when
stale_drive_ticks reaches ceil(0.020 / 0.001) = 20, i.e. on the 20th tick without a new state.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
import zenoh
from integration.harness import Stack
from ipc1_harness import Rig, SimDrive

from ipc1_control.bases import Mode
from ipc1_control.commands import parse_command
from ipc1_control.executive import DRIVE_LOST
from ipc1_control.jog import JogCommand
from link.bus import DriveState
from omnilab.errors import ConfigError
from omnilab.robot import Robot, load_robot
from omnilab.runtime import Tick
from omnilab_app.launcher import ProcessGroup
from sim.plant import Plant


class QuietDrive(SimDrive):
    """SimDrive that can go quiet: the same (old) state again, as a silent bus delivers."""

    def __init__(self, plant: Plant):
        super().__init__(plant)
        self.quiet = False
        self._given: DriveState | None = None
        self.duties: list[tuple[float, ...]] = []

    def send_duties(self, duties: Sequence[float], t_s: float) -> None:
        self.duties.append(tuple(duties))
        super().send_duties(duties, t_s)

    def latest_state(self) -> DriveState | None:
        if not self.quiet:
            self._given = self.state
        return self._given


def quiet_rig(robot: Robot, sonar_period_s: float | None = None) -> tuple[Rig, QuietDrive]:
    rig = Rig(robot, sonar_period_s=sonar_period_s)
    drive = QuietDrive(rig.plant)
    drive.state = rig.drive.state
    rig.drive = drive
    rig.c.drive = drive
    return rig, drive


def events(rig: Rig, name: str) -> list[dict[str, Any]]:
    return [e for e in rig.c.events if e["event"] == name]


@pytest.fixture
def robot() -> Robot:
    """The default robot with the 20 ms drive timeout the derivations here use (the shipped
    default is 40 ms; the arithmetic is the same)."""
    return load_robot(None, ["amplifier.drive_timeout_s=0.02"])


def test_the_hold_starts_on_the_20th_tick_without_a_state(robot: Robot) -> None:
    rig, drive = quiet_rig(robot)
    rig.run(0.1)
    assert rig.c.drive_timeout_ticks == 20  # ceil(0.020 s / 0.001 s)
    drive.quiet = True
    t_last = rig.t - robot.rates.servo_period_s  # the last tick that took a new state
    ticks = 0
    while not rig.c.drive_lost and ticks < 30:
        rig.step()
        ticks += 1
    assert ticks == 20
    (lost,) = events(rig, "drive_lost")
    assert lost["ticks"] == 20
    assert lost["since"] == pytest.approx(t_last, abs=1e-9)
    assert rig.c.system.mode is Mode.PAUSED and rig.c.system.mode_reason == DRIVE_LOST


def test_a_gap_shorter_than_the_timeout_is_no_hold(robot: Robot) -> None:
    rig, drive = quiet_rig(robot)
    rig.run(0.1)
    drive.quiet = True
    for _ in range(19):  # one tick short of the 20 that make a hold
        rig.step()
    drive.quiet = False
    rig.run(0.05)
    assert not events(rig, "drive_lost") and not rig.c.drive_lost
    assert rig.c.system.mode is Mode.IDLE


def test_late_ticks_back_to_back_or_a_clock_gap_alone_are_no_hold(robot: Robot) -> None:
    rig, drive = quiet_rig(robot)
    rig.run(0.1)
    drive.quiet = True
    dt = robot.rates.servo_period_s
    # IPC-1 catching up after a stall of its own: 25 late ticks run back to back, in no clock
    # time, while the world (which has not run either) writes nothing new: not 20 ms of silence.
    for i in range(25):
        rig.c.servo_task(Tick(index=10_000 + i, t=rig.clock.now(), period_s=dt))
    assert rig.c.stale_drive_ticks == 25 and not rig.c.drive_lost
    # Then the world catches up the same 25 steps (its own scheduler's catch-up, ~80 us a step),
    # with the duty IPC-1 held, and IPC-1 ticks once in the middle of it: no two states it uses
    # are 20 ms of world time apart, and the world's time is IPC-1's again.
    drive.quiet = False
    for steps in (13, 12):
        for _ in range(steps):
            rig.plant.step(dt)
            rig.seq += 1
            drive.state = rig.plant.drive_state(rig.seq, rig.seq, False)
        if steps == 13:
            rig.sched.step()
    rig.run(0.01)
    drive.quiet = True
    # Both processes descheduled 50 ms together, IPC-1 wakes first: one tick sees an old state
    # 50 ms after the last new one, but 1 tick is not the 20 a hold needs (the world writes again
    # within the next tick or two).
    rig.clock.advance(0.05)
    rig.step()
    assert not rig.c.drive_lost
    drive.quiet = False
    rig.run(0.01)
    assert not events(rig, "drive_lost")


def test_hold_then_back_resyncs_to_where_a_push_moved_the_wheels(robot: Robot) -> None:
    rig, drive = quiet_rig(robot)
    rig.run(0.2)
    drive.quiet = True
    rig.run(0.025)  # hold from the 20th tick
    assert rig.c.drive_lost
    updates = rig.c.overload.updates  # the overload check's runs so far
    # While nobody measures, something shoves the robot 0.2 m/s forward (4 N s on 20 kg).
    rig.plant.push(4.0, 0.0, 0.0)
    n_before = len(drive.duties)
    rig.run(0.3)
    held = drive.duties[n_before:]
    assert held and all(d == (0.0, 0.0, 0.0) for d in held)  # duties zero throughout
    wheels = rig.c.system.wheels
    # Targets frozen at the (last) measured position: no following error builds up.
    assert list(wheels.target_rad) == list(wheels.position_rad)
    assert rig.c.overload.updates == updates  # no overload timers run on a hold
    x_push, _, _ = rig.truth_xy()
    assert x_push > 0.01  # the push moved it (0.2 m/s, braked by the shorted motors)

    drive.quiet = False
    rig.step()  # one fresh state: the wheels' speed needs two, the hold goes on
    assert rig.c.drive_lost and drive.duties[-1] == (0.0, 0.0, 0.0)
    rig.step()  # the back tick: the second fresh state, still no closed loop
    (back,) = events(rig, "drive_back")
    assert back["quiet_s"] == pytest.approx(0.025 + 0.3 + 0.001, abs=2e-3)
    assert drive.duties[-1] == (0.0, 0.0, 0.0)
    wheels = rig.c.system.wheels
    # The targets are where the wheels are now, not where they were when the bus went quiet.
    assert list(wheels.target_rad) == list(wheels.position_rad)
    assert rig.c.system.mode is Mode.IDLE and not rig.c.drive_lost
    x_back, _, _ = rig.truth_xy()
    rig.run(0.2)
    # No lurch: had the targets stayed where the push found the wheels, the PID would drag the
    # robot back by the whole push (several cm, duty saturated); re-synced, it just holds.
    x_after, _, _ = rig.truth_xy()
    assert abs(x_after - x_back) < 0.005
    assert max(abs(d) for duty in drive.duties[-200:] for d in duty) < 0.3
    assert rig.c.overload.updates > updates  # the check runs again once the loop is closed
    assert not events(rig, "estop")


def test_a_mission_pauses_on_a_quiet_bus_and_replans_from_the_measured_pose(robot: Robot) -> None:
    rig, drive = quiet_rig(robot, sonar_period_s=0.05)  # the empty room: clear ahead
    rig.run(0.1)
    rig.start("speed 0.3\naccel 0.5\nline by 1 0\n")
    rig.run(1.2)  # well into the line (ramp 0.6 s to 0.3 m/s)
    assert rig.c.mission.phase.value == "running"
    drive.quiet = True
    rig.run(0.02)
    assert rig.c.drive_lost
    rig.run(0.02)  # the next mission step (10 ms) has paused it
    (pause,) = events(rig, "pause")
    assert pause["cause"] == DRIVE_LOST
    # Nothing is interpolated while the bus is quiet: no plan in the planning base (no braking
    # plan either: there is no loop to brake with), so kinematics outputs zero displacement.
    rig.run(0.3)
    assert rig.c.planning.plan is None and rig.c.mission.phase.value == "paused"
    assert rig.c.commanded.vx_m_s == 0.0
    assert rig.c.mission.paused and rig.c.system.mode_reason == DRIVE_LOST
    drive.quiet = False
    assert rig.run(10.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    assert [e["why"] for e in events(rig, "resume")] == ["drive back"]
    assert len(events(rig, "replan")) == 1
    assert not events(rig, "estop")
    # The rest was replanned from the measured pose to the same goal, (1, 0): the odometer
    # counted the coasting during the gap (one straight increment, exact on a line).
    x, y, _ = rig.truth_xy()
    assert math.hypot(x - 1.0, y) < 0.01


def test_a_robot_description_may_ask_for_the_operator_after_a_drive_loss() -> None:
    # mission.after_drive_loss = "wait": the same loss, but when the drive is back the mission
    # stays paused (cause "operator") however clear the way, until the operator resumes; then
    # it replans from the measured pose and ends on the line's goal as above.
    robot = load_robot(None, ["amplifier.drive_timeout_s=0.02", 'mission.after_drive_loss="wait"'])
    rig, drive = quiet_rig(robot, sonar_period_s=0.05)
    rig.run(0.1)
    rig.start("speed 0.3\naccel 0.5\nline by 1 0\n")
    rig.run(1.2)
    drive.quiet = True
    rig.run(0.3)
    drive.quiet = False
    rig.run(3.0)  # back for longer than any clear-way hold (mission.HOLD_S, 1 s)
    assert rig.c.mission.phase.value == "paused" and rig.c.mission.cause.value == "operator"
    (changed,) = events(rig, "pause_cause")
    assert (changed["was"], changed["cause"]) == (DRIVE_LOST, "operator")
    assert not events(rig, "resume")
    replies: list[dict[str, Any]] = []
    rig.c.submit(parse_command({"cmd": "resume"}, robot), replies.append)  # the operator
    rig.step()
    assert replies and replies[0]["ok"], replies
    assert rig.run(10.0, rig.mission_over)
    assert rig.c.mission.phase.value == "done"
    assert [e["why"] for e in events(rig, "resume")] == ["operator"]
    x, y, _ = rig.truth_xy()
    assert math.hypot(x - 1.0, y) < 0.01


def _cruise(robot: Robot) -> tuple[Rig, QuietDrive]:
    """A 1 m line at 0.3 m/s (accel 0.5: at cruise after 0.6 s), well into the cruise."""
    rig, drive = quiet_rig(robot, sonar_period_s=0.05)  # the empty room: clear ahead
    rig.run(0.1)
    rig.start("speed 0.3\naccel 0.5\nline by 1 0\n")
    assert rig.run(5.0, lambda: rig.plant.truth().vx > 0.29)
    return rig, drive


def _world_frozen(rig: Rig, drive: QuietDrive, ms: int) -> None:
    """The world process stopped (SIGSTOP, a starved machine): IPC-1 ticks on, the physics does
    not advance and no state comes; the robot keeps its speed in world time."""
    drive.quiet = True
    for _ in range(ms):
        rig.sched.step()
    drive.quiet = False


def _world_ahead(rig: Rig, ms: int) -> None:
    """The world runs `ms` steps on the last duties between two of IPC-1's ticks: a stalled
    world catching up its time line in a burst (its scheduler does, up to 0.5 s)."""
    for _ in range(ms):
        rig.plant.step(rig.dt)
        rig.seq += 1
        rig.drive.state = rig.plant.drive_state(rig.seq, rig.seq, False)


def _world_starved(rig: Rig, ms: int, every: int) -> None:
    """The world process starved (beside CPU hogs one made a step every 5-20 ms): for `ms` of
    IPC-1's ticks the world steps once every `every` of them, each state one step on."""
    for i in range(1, ms + 1):
        rig.sched.step()
        if i % every == 0:
            _world_ahead(rig, 1)


def _ipc1_away(rig: Rig, ms: int) -> None:
    """IPC-1 descheduled: the world runs on with the last duties (its 50 ms watchdog not
    reached), then IPC-1's scheduler finds itself late (catch-up or resync, as on a real clock)."""
    _world_ahead(rig, ms)
    rig.clock.advance(ms * rig.dt)


def _peak_decel_m_s2(rig: Rig, seconds: float) -> float:
    """Run; the hardest braking of the body by ground truth, over 5 ms (1 ms is noise)."""
    speeds = []
    for _ in range(round(seconds / rig.dt)):
        rig.step()
        speeds.append(rig.plant.truth().vx)
    return max((a - b) / 0.005 for a, b in zip(speeds[:-5], speeds[5:], strict=True))


ARC_TRANSLATE = (Path(__file__).parent.parent / "examples" / "arc_translate.task").read_text()


@pytest.mark.parametrize("at_s", [0.3, 2.0, 3.5])
def test_a_hold_mid_arc_leaves_no_offset_in_where_the_mission_ends(
    robot: Robot, at_s: float
) -> None:
    # examples/arc_translate.task: an arc to (1, 1), wait, a relative arc to (2, 0). The arc is
    # replanned after the hold from the odometer pose to its own end, and the relative arc
    # starts where the robot is after the wait, so a hold must not change where the mission
    # ends. It did, by 1.3-1.8 mm (more than the 1 mm tests/test_run_headless.py allows): the
    # wheels' targets, left where the landing put them, were moved on by the replanned rest
    # from the odometer pose, which lagged them by the servo's following error of that moment.
    # The same mission without the hold ends at the reference below; with it, within the
    # servo's settling of the in-position wait (0.01-0.02 mm seen), allowed 0.2 mm.
    def end_pose(hold_at_s: float | None) -> tuple[float, float]:
        rig, _ = quiet_rig(robot, sonar_period_s=0.05)  # the empty room: clear ahead
        rig.run(0.1)
        rig.start(ARC_TRANSLATE)
        if hold_at_s is not None:
            rig.run(hold_at_s)
            _ipc1_away(rig, 45)  # 45 world steps > the 20 ms drive timeout here: a hold
        assert rig.run(30.0, rig.mission_over) and rig.c.mission.phase.value == "done"
        assert len(events(rig, "drive_lost")) == (0 if hold_at_s is None else 1)
        assert len(events(rig, "replan")) == (0 if hold_at_s is None else 1)
        pose = rig.c.system.pose
        return pose.x_m, pose.y_m

    reference = end_pose(None)
    assert math.hypot(reference[0] - 2.0, reference[1]) < 0.001  # the plan's end, settled
    held = end_pose(at_s)
    assert math.hypot(held[0] - reference[0], held[1] - reference[1]) < 0.0002, (held, reference)


@pytest.mark.parametrize("spell", ["world frozen", "ipc1 away", "world ahead", "world starved"])
def test_a_hold_at_cruise_lands_within_the_braking_limit_and_ends_on_target(
    robot: Robot, spell: str
) -> None:
    # 30 ms beyond the 20 ms timeout at 0.3 m/s. Targets standing still on the fresh counts
    # (what the servo did before landing) braked at the amplifier's 6 A, 108 N at each rim
    # against 52 N of grip: ~4.5 m/s^2 with the tyres slipping, the odometer short of the truth
    # by what the body slid (2-12 cm over a starved run). Landing ramps the measured speed to
    # rest at the robot's hardest braking, limits.max_accel_m_s2 = 1 m/s^2 on average; the PID
    # lags the first milliseconds of the ramp, so allow 2 m/s^2 peak, still far from the
    # tyres' mu g = 7.8 m/s^2, where slip begins.
    rig, drive = _cruise(robot)
    if spell == "world frozen":
        _world_frozen(rig, drive, 50)
    elif spell == "ipc1 away":
        _ipc1_away(rig, 50)
    elif spell == "world ahead":
        _world_ahead(rig, 50)
    else:  # one world step in 3 ticks: its time falls 2 ms behind every 3, 20 after ~30 ticks
        _world_starved(rig, 60, 3)
    assert _peak_decel_m_s2(rig, 0.5) < 2.0
    (lost,) = events(rig, "drive_lost")
    # Which way round it was: no state on IPC-1's clock; 50 ms of world time between two states
    # and as long on IPC-1's clock; or only in world time (IPC-1 on time, 1 ms between them);
    # or states coming, but the world's time 20 ms behind IPC-1's clock.
    why = {
        "world frozen": "no state",
        "ipc1 away": "ipc1 late",
        "world ahead": "world ahead",
        "world starved": "world behind",
    }
    assert lost["why"] == why[spell]
    (back,) = events(rig, "drive_back")
    # It landed from the speed it had: 0.3 m/s along x is 0.3 cos(30) / 0.05 = 5.2 rad/s on
    # the wheels at 60 and 300 deg, none on the one at 180 deg (it rolls on its rollers).
    speeds = sorted(abs(w) for w in back["wheel_speeds_rad_s"])
    assert speeds[0] < 0.3 and speeds[1] == pytest.approx(5.2, abs=0.4)
    assert rig.run(10.0, rig.mission_over) and rig.c.mission.phase.value == "done"
    assert [e["why"] for e in events(rig, "resume")] == ["drive back"]
    assert not events(rig, "estop")
    # No slip: the odometer and the truth agree, and the robot ends at the goal (1, 0).
    x, y, _ = rig.truth_xy()
    pose = rig.c.system.pose
    assert math.hypot(x - pose.x_m, y - pose.y_m) < 0.002
    assert math.hypot(x - 1.0, y) < 0.005


def test_a_jog_held_through_a_hold_comes_back_from_rest_without_sliding(robot: Robot) -> None:
    # A full-speed jog, the key repeating within its deadman all along, and IPC-1 away 50 ms
    # (a hold): the servo lands the wheels to rest and discards what kinematics delivers
    # meanwhile. The jog must ramp up again from rest once the landing is over: had its ramp
    # run on (the bug: it did, from the next key repeat), the wheels at rest would meet the
    # full jog speed at once, the loop answer at full duty and the tyres slide (and the
    # overload check see current the body's motion does not explain: a false e-stop).
    # Sliding is a tyre force at its grip limit f_max = mu m g / n with the rim speed running
    # away from the ground: below it the tyre's slip is its force over its stiffness, at most
    # f_max / k. The jog's acceleration (limits.max_accel_m_s2 = 1 m/s^2) needs a fraction of
    # mu g = 7.8 m/s^2, so a ramp from rest never slides.
    rig = Rig(robot)
    rig.run(0.1)
    rig.c.jog.set_speed(robot.limits.max_speed_m_s)
    creep_max_m_s = rig.plant.traction_limit_n / rig.plant.tyre_stiffness

    k = 0

    def jog(seconds: float, until: Callable[[], bool] = lambda: False) -> float:
        """Jog forward, the key repeated every 50 ms; the worst tyre slip [m/s]."""
        nonlocal k
        worst = 0.0
        for _ in range(round(seconds / rig.dt)):
            if k % 50 == 0:
                rig.c.jog.command(JogCommand.FORWARD)
            k += 1
            rig.step()
            worst = max(worst, *map(abs, rig.plant.slip_m_s))
            if until():
                break
        return worst

    jog(1.5)  # at full speed: max_speed / max_accel = 0.85 s of ramp
    assert rig.plant.truth().vx == pytest.approx(robot.limits.max_speed_m_s, rel=0.02)
    _ipc1_away(rig, 50)
    # The catch-up, the hold and the landing (its braking is test_a_hold_at_cruise_...'s).
    jog(2.0, lambda: bool(events(rig, "drive_back")) and not rig.c.landing)
    assert len(events(rig, "drive_lost")) == 1 and len(events(rig, "drive_back")) == 1
    assert rig.plant.truth().vx < 0.05  # landed
    worst = jog(2.0)  # the ramp back up to full speed
    assert not events(rig, "estop")
    assert worst <= creep_max_m_s * (1 + 1e-9), (worst, creep_max_m_s)
    assert rig.plant.truth().vx == pytest.approx(robot.limits.max_speed_m_s, rel=0.02)


def test_ipc1_away_shorter_than_the_timeout_is_no_hold(robot: Robot) -> None:
    rig, _ = _cruise(robot)
    _ipc1_away(rig, 19)  # 20 world steps between two states used: 19 missed, under 20
    rig.run(0.1)
    assert not events(rig, "drive_lost")


def test_an_estop_stays_latched_across_a_quiet_bus(robot: Robot) -> None:
    rig, drive = quiet_rig(robot)
    rig.run(0.1)
    rig.c.trigger_estop(rig.t, "operator")
    drive.quiet = True
    rig.run(0.1)
    assert rig.c.drive_lost and rig.c.system.mode is Mode.ESTOP  # the hold does not hide it
    drive.quiet = False
    rig.run(0.05)
    assert rig.c.system.mode is Mode.ESTOP and not rig.c.servo.enabled
    assert [e["event"] for e in rig.c.events][-3:] == ["estop", "drive_lost", "drive_back"]


def test_drive_timeout_must_be_shorter_than_the_amplifier_watchdog() -> None:
    with pytest.raises(ConfigError) as info:
        load_robot(None, ["amplifier.drive_timeout_s=0.05"])  # = watchdog_s (50 ms)
    assert "amplifier.drive_timeout_s" in str(info.value)
    assert load_robot(None, ["amplifier.drive_timeout_s=0.049"]).amplifier.drive_timeout_s == 0.049


def test_drive_bus_is_shm_or_zenoh() -> None:
    assert load_robot().network.drive_bus == "shm"
    assert load_robot(None, ["network.drive_bus=zenoh"]).network.drive_bus == "zenoh"
    with pytest.raises(ConfigError) as info:
        load_robot(None, ["network.drive_bus=udp"])
    message = str(info.value)
    assert "network.drive_bus" in message and "'shm'" in message and "'zenoh'" in message


# -- real processes ----------------------------------------------------------------------------


@pytest.fixture
def stack(processes: ProcessGroup, net_overrides: list[str], tmp_path: Path) -> Iterator[Stack]:
    s = Stack(processes, net_overrides, tmp_path)
    try:
        yield s
    finally:
        s.close()


class SimStatus:
    """The world's 1 Hz `sim/status` reports."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self.reports: list[dict[str, Any]] = []
        self._lock = threading.Lock()

        def on_status(sample: zenoh.Sample) -> None:
            with self._lock:
                self.reports.append(json.loads(sample.payload.to_bytes()))

        self.sub = session.declare_subscriber(key, on_status)

    @property
    def latest(self) -> dict[str, Any] | None:
        with self._lock:
            return self.reports[-1] if self.reports else None

    def close(self) -> None:
        self.sub.undeclare()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_mission_runs_on_the_zenoh_drive_bus(stack: Stack) -> None:
    stack.up(sets=["network.drive_bus=zenoh"])
    assert stack.session is not None
    status = SimStatus(stack.session, stack.keys.sim_status)
    try:
        stack.require(lambda: status.latest is not None, 10.0, "sim/status")
        latest = status.latest
        assert latest is not None and latest["drive_bus"] == "zenoh"
        assert {"t", "scheduler", "counters"} <= set(latest)
        start = stack.settle()
        t0 = time.monotonic()
        # The 1 kHz Zenoh drive bus loads the machine (0.5 core): allow the reply 10 s.
        stack.client.timeout_s = 10.0
        reply = stack.client.start_text("speed 0.3\nline by 0.5 0\n")
        assert reply["ok"], reply
        stack.wait_event("mission_done", 30.0, after_t=t0)
        end = stack.settle()
        # 0.5 m along the robot's x from where it stood (the empty room's start faces +x);
        # the in-position band and roller slip leave a few millimetres on time, but a starved
        # machine's late ticks and catch-ups slip more (23 mm seen): the 5 cm the fault
        # scenarios of test_missions allow.
        assert math.hypot(end.x - start.x - 0.5, end.y - start.y) < 0.05, (end, start)
        assert stack.find("estop") is None
    finally:
        status.close()


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_world_stopped_for_0_3_s_under_a_jog_is_a_hold_not_an_estop(stack: Stack) -> None:
    stack.up(roles=("sim", "ipc1"))  # the default drive bus: shm
    assert stack.session is not None
    status = SimStatus(stack.session, stack.keys.sim_status)
    try:
        stack.require(lambda: status.latest is not None, 10.0, "sim/status")
        assert (status.latest or {})["drive_bus"] == "shm"
        client = stack.client
        assert client.speed(0.2)["ok"]

        def jog_for(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                assert client.jog("forward")["ok"]  # a held key: repeats within the deadman
                time.sleep(0.1)

        jog_for(1.0)
        stack.group.signal("sim", signal.SIGSTOP)
        try:
            time.sleep(0.3)
        finally:
            stack.group.signal("sim", signal.SIGCONT)
        x_cont = stack.truth.now.x
        jog_for(1.0)
        lost = stack.wait_event("drive_lost", 5.0)
        back = stack.wait_event("drive_back", 5.0)
        # The hold began after the timeout and ended when the world ran again: the quiet spell
        # is the 0.3 s stop (load can lengthen it; it cannot be shorter than the timeout).
        assert lost["t"] <= back["t"]
        assert stack.robot.amplifier.drive_timeout_s <= back["quiet_s"] < 3.0, back
        assert stack.find("estop") is None, stack.logs()
        report = stack.status()
        assert report["mode"] != "estop" and not report["executive"]["drive_lost"]
        # The jog was taken up again after the hold: a second of 0.2 m/s (0.2 s of ramp) drives
        # about 0.18 m forward; half of it is plenty on a loaded machine.
        moved = stack.truth.now.x - x_cont
        assert moved > 0.09, f"moved {moved:.3f} m after the hold{stack.logs()}"
    finally:
        status.close()


def test_a_pause_whose_cause_changes_says_so_and_keeps_its_own_wait(robot: Robot) -> None:
    # Paused for a box (it appears at 2 s, ahead of the line); a drive hold during that pause
    # makes the cause "drive bus lost", and the end of the hold gives the obstacle pause back
    # (it still waits for clear + its hold time): each change is a `pause_cause` event.
    from sim.worldfile import Box, Event, World

    box = Box(id="b", center_m=(2.0, 0.0), size_m=(0.3, 0.6))
    world = World(
        name="box",
        event=(Event(at=2.0, action="add", box=box), Event(at=7.0, action="remove", id="b")),
    )
    rig = Rig(robot, world, sonar_period_s=0.05)
    drive = QuietDrive(rig.plant)
    drive.state = rig.drive.state
    rig.drive = rig.c.drive = drive
    rig.run(0.2)
    rig.start("speed 0.4\naccel 0.5\nline by 3 0\n")
    assert rig.run(8.0, lambda: rig.c.mission.phase.value == "paused")
    assert [p["cause"] for p in events(rig, "pause")] == ["obstacle"]
    rig.run(0.5)  # at rest, waiting for the box to go
    drive.quiet = True
    rig.run(0.1)
    drive.quiet = False
    rig.run(0.2)
    changes = [(e["was"], e["cause"]) for e in events(rig, "pause_cause")]
    assert changes == [("obstacle", DRIVE_LOST), (DRIVE_LOST, "obstacle")], changes
    assert rig.c.mission.paused and rig.c.system.mode_reason == "obstacle"
    assert rig.run(15.0, rig.mission_over) and rig.c.mission.phase.value == "done"
    (resume,) = events(rig, "resume")
    assert resume["why"] == "clear" and resume["t"] >= 7.0 + 1.0 - 0.05  # box gone + hold
