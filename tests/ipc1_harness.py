"""In-process rig for IPC-1 tests: the Controller and the world's Plant on one VirtualClock.

Each `step()` is one 1 ms tick: the scheduler runs IPC-1's tasks (servo reads the latest drive
state and sends duties), then the plant integrates 1 ms with those duties and produces the next
drive state, as the world process would. Sonar readings can be fed straight into the sensor base
from the world's SonarModel (bypassing IPC-2 and the serial line).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from ipc1_control.executive import Controller, make_scheduler
from link.bus import DriveState
from missions import parse_mission
from omnilab.robot import Robot
from omnilab.runtime import VirtualClock
from sim.plant import Plant
from sim.sonar import SonarModel
from sim.worldfile import World


class SimDrive:
    """The drive bus, in memory: duties go straight to the plant."""

    def __init__(self, plant: Plant):
        self.plant = plant
        self.state: DriveState | None = None
        self.sent = 0

    def send_duties(self, duties: Sequence[float], t_s: float) -> None:
        self.plant.set_duties(duties)
        self.sent += 1

    def latest_state(self) -> DriveState | None:
        return self.state


class Rig:
    def __init__(
        self,
        robot: Robot,
        world: World | None = None,
        *,
        sonar_period_s: float | None = None,
    ):
        self.robot = robot
        self.world = world or World(name="test")
        self.clock = VirtualClock()
        self.dt = robot.rates.servo_period_s
        self.sched = make_scheduler(robot, self.clock)
        self.plant = Plant(robot, self.world)
        self.drive = SimDrive(self.plant)
        self.seq = 0
        self.drive.state = self.plant.drive_state(0, 0, False)
        self.c = Controller(robot, self.drive)
        self.c.install(self.sched)
        self.sonar = SonarModel(self.plant, robot.sonar, self.world.sonar)
        self.sonar_every = None if sonar_period_s is None else round(sonar_period_s / self.dt)
        self.ticks = 0
        self.watch: list[Callable[[Rig], None]] = []

    @property
    def t(self) -> float:
        return self.plant.t

    def step(self) -> None:
        self.sched.step()
        self.plant.step(self.dt)
        self.seq += 1
        self.drive.state = self.plant.drive_state(self.seq, self.seq, False)
        self.ticks += 1
        if self.sonar_every and self.ticks % self.sonar_every == 0:
            for i in range(len(self.robot.sonar.transducer)):
                echo = self.sonar.ping(i, self.plant.t)
                self.c.store_reading(i, self.sonar.echo_to_range_m(echo), self.clock.now())
        for w in self.watch:
            w(self)

    def run(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Step for up to `seconds`; return True if `until()` became true."""
        for _ in range(round(seconds / self.dt)):
            self.step()
            if until is not None and until():
                return True
        return until() if until is not None else False

    def start(self, text: str) -> None:
        self.c.mission.start(parse_mission(text, robot=self.robot), self.clock.now())

    def mission_over(self) -> bool:
        return not self.c.mission.running

    def truth_xy(self) -> tuple[float, float, float]:
        tr = self.plant.truth()
        return tr.x, tr.y, tr.heading


def hypot(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])
