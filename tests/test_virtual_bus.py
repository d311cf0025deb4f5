"""The virtual run's shortcuts against what they replace (omnilab_app/virtual.py).

* The in-memory drive bus hands `DriveCommand` / `DriveState` objects over
  (`WorldCore.tick_command`) instead of the `drive/cmd` / `drive/state` payloads; the wire
  (link/bus.py) rounds duties and currents to float32 and carries counts, sequence numbers,
  times and the watchdog flag exactly, so the objects must hold exactly what a decoded payload
  holds, tick for tick.
* One loop runs the three hosts' tasks; each host's own `Scheduler.step` is the reference: the
  same ticks must give the same IPC-1 report (which carries the scheduler's tick count and every
  task's run count) and the same world.
"""

from __future__ import annotations

import math

from link.bus import DriveCommand, DriveState, decode_drive_state, encode_drive_command
from omnilab.robot import Robot
from omnilab_app.virtual import MemoryDriveBus, VirtualRun
from sim.process import WorldCore
from sim.worldfile import World


def _duties(k: int) -> tuple[float, float, float]:
    """A command per tick with values float32 cannot hold exactly (1/3, 0.1) and one past the
    amplifier's saturation (1.2), changing sign, so rounding and clamping both act."""
    a = 0.1 + 0.3 * math.sin(k / 50.0)
    return (a, -1.0 / 3.0, 1.2 if k % 200 < 100 else -0.7)


def test_memory_bus_objects_equal_decoded_payloads(robot: Robot) -> None:
    wire, memory = WorldCore(robot, World(name="a")), WorldCore(robot, World(name="b"))
    bus = MemoryDriveBus()
    watchdog_ticks = math.ceil(robot.amplifier.watchdog_s / robot.rates.physics_period_s)
    quiet = range(400, 400 + watchdog_ticks + 20)  # no command: the watchdog must zero both
    seq = 0
    seen_watchdog = 0
    for k in range(700):
        t = k * robot.rates.servo_period_s
        if k not in quiet:
            seq += 1
            wire.latest_cmd = encode_drive_command(DriveCommand(seq, t, _duties(k)))
            bus.send_duties(_duties(k), t)
        from_wire = decode_drive_state(wire.tick())
        bus.exchange(memory)  # the world's physics tick on the in-memory bus
        from_memory = bus.latest_state()
        assert isinstance(from_memory, DriveState)
        assert from_memory == from_wire, f"tick {k}"
        seen_watchdog += from_wire.watchdog
    # The quiet stretch outlasts watchdog_s by 20 ticks: about 20 states with the flag on
    # (the first tick without a command is still within the watchdog).
    assert 15 <= seen_watchdog <= 21
    assert wire.counters.watchdog_trips == memory.counters.watchdog_trips == 1
    assert wire.plant.t == memory.plant.t  # same steps, same world time
    assert wire.plant.truth() == memory.plant.truth()


def test_non_finite_duty_is_dropped_like_a_bad_payload(robot: Robot) -> None:
    """The decoder refuses a payload with a NaN duty (BusError: counted, nothing applied);
    tick_command counts and drops the same command object."""
    wire, memory = WorldCore(robot, World(name="a")), WorldCore(robot, World(name="b"))
    good = DriveCommand(1, 0.0, (0.5, 0.5, 0.5))
    bad = DriveCommand(2, 0.001, (0.5, math.nan, 0.5))
    wire.latest_cmd = encode_drive_command(good)
    wire.tick()
    memory.tick_command(good)
    wire.latest_cmd = encode_drive_command(bad)
    wire.tick()
    memory.tick_command(bad)
    for core in (wire, memory):
        assert core.counters.bad_commands == 1
        assert core.cmd_seq == 1  # the good command stays applied
        assert core.plant.drive.duty == [0.5, 0.5, 0.5]


def test_one_loop_runs_the_hosts_as_their_schedulers_do(robot: Robot) -> None:
    """1.5 s of a short mission (through boot, the start, the first trapezoid): one loop
    (the default) against each host's Scheduler.step (the loop's reference, used when the hosts'
    base ticks differ). Everything IPC-1 reports and the world's state must be equal."""
    mission = "speed 0.3\naccel 0.5\nline by 0.3 0\n"
    one, three = (
        VirtualRun(robot, World(name="r"), seed=5),
        VirtualRun(robot, World(name="r"), seed=5),
    )
    three._one_tick = False  # the reference path: three Scheduler.step per millisecond
    assert one._one_tick  # the default robot's hosts share the 1 ms base tick
    for run in (one, three):
        run.boot()
        run.start_mission(mission)
        for _ in range(1500):
            run.step()
    assert one.ticks == three.ticks and one.clock.now() == three.clock.now()
    t = one.clock.now()
    assert one.controller.snapshot(t) == three.controller.snapshot(t)
    assert one.controller.snapshot(t).executive["ticks"] == one.ticks
    for a, b in zip(one._hosts, three._hosts, strict=True):
        assert a.task_stats() == b.task_stats()
        assert a.stats.summary() == b.stats.summary()
        assert a.tick == b.tick == one.ticks
    assert one.world.plant.truth() == three.world.plant.truth()
    assert one.events == three.events
