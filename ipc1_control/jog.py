"""Keyboard jog (paper module c): key commands become a body twist that skips planning.

Design
------
* Pure: `JogController` keeps its own time, advanced only by `step(dt_s)`; the caller (the
  mission step, every 10 ms) feeds commands with `command()` and writes the returned twist to the
  planning base, from which kinematics turns it into the period displacement.
* Directions are body-frame unit vectors, so a diagonal moves at the jog speed along the diagonal
  (each axis at speed / sqrt 2), not at speed * sqrt 2. Rotation is in place, both ways, at a turn
  rate that is the same fraction of the robot's max turn rate as the jog speed is of its max speed
  (unless set explicitly), so one menu setting scales both.
* Deadman: a terminal sends a held key as repeats (after a ~0.5 s initial delay, then ~30/s); with
  no new command for `robot.limits.jog_deadman_s` (default 0.6 s, longer than that delay) the target
  drops to zero and the robot ramps to rest.
* Ramps: the linear velocity vector changes by at most max_accel * dt per step (a vector limit, so
  the direction of a diagonal is kept while ramping), the yaw rate by at most max_turn_accel * dt.
* A speed above the robot's limit is refused with a UsageError saying the limit and its key (the
  command edge replies with that reason); the current speed is never exceeded or silently changed.
* A velocity command (`command_velocity`, ROS 2's /cmd_vel through `omnilab ros2`) is a target
  twist instead of a direction, under the same deadman and ramps; one beyond the robot's limits is
  clamped to them (the linear vector scaled, keeping its direction) and counted, as
  ros2_controllers' speed limiter does, instead of refused: a stream of them is a joystick.
"""

from __future__ import annotations

import enum
import math

from ipc1_control.limiter import TwistLimiter
from omnilab.errors import UsageError
from omnilab.geometry import Twist
from omnilab.robot import Limits

_S = 1.0 / math.sqrt(2.0)


class JogCommand(enum.Enum):
    """Jog keys: value = (x, y) body-frame unit direction, yaw sign (+1 counter-clockwise)."""

    FORWARD = (1.0, 0.0, 0)
    BACK = (-1.0, 0.0, 0)
    LEFT = (0.0, 1.0, 0)
    RIGHT = (0.0, -1.0, 0)
    FORWARD_LEFT = (_S, _S, 0)
    FORWARD_RIGHT = (_S, -_S, 0)
    BACK_LEFT = (-_S, _S, 0)
    BACK_RIGHT = (-_S, -_S, 0)
    ROTATE_LEFT = (0.0, 0.0, 1)  # counter-clockwise
    ROTATE_RIGHT = (0.0, 0.0, -1)  # clockwise
    STOP = (0.0, 0.0, 0)

    @classmethod
    def parse(cls, text: str) -> JogCommand:
        """`forward`, `back-left`, `rotate_right`, `ccw`, ... -> a command; UsageError otherwise."""
        key = text.strip().lower().replace("-", "_").replace(" ", "_")
        key = _ALIASES.get(key, key)
        try:
            return cls[key.upper()]
        except KeyError:
            names = ", ".join(c.name.lower() for c in cls)
            raise UsageError(f"unknown jog direction {text!r}; expected one of: {names}") from None


_ALIASES = {
    "backward": "back",
    "backwards": "back",
    "ccw": "rotate_left",
    "cw": "rotate_right",
    "left_forward": "forward_left",
    "right_forward": "forward_right",
    "left_back": "back_left",
    "right_back": "back_right",
}


def check_jog_speed(limits: Limits, speed_m_s: float) -> float:
    """The one check of a jog speed (the `speed` command's edge and `set_speed` both use it):
    in (0, limits.max_speed_m_s], else a UsageError saying the range and its key."""
    limit = limits.max_speed_m_s
    if not (math.isfinite(speed_m_s) and 0.0 < speed_m_s <= limit):
        raise UsageError(
            f"jog speed {speed_m_s} m/s is out of range (0, {limit}] (limits.max_speed_m_s)"
        )
    return speed_m_s


class JogController:
    """Deadman-guarded, acceleration-limited jog twist generator."""

    def __init__(self, limits: Limits, *, speed_m_s: float | None = None):
        self.limits = limits
        self.limiter = TwistLimiter(limits.max_accel_m_s2, limits.max_turn_accel_rad_s2)
        self.deadman_s = limits.jog_deadman_s
        self._speed_m_s = limits.jog_speed_m_s
        self._turn_rate_rad_s = self._matching_turn_rate(self._speed_m_s)
        if speed_m_s is not None:
            self.set_speed(speed_m_s)
        self._command = JogCommand.STOP
        self._velocity: Twist | None = None  # a velocity command's target, instead of a direction
        self.clamped = 0  # velocity commands beyond the limits, clamped to them
        self._age_s = math.inf  # time since the last command [s]
        self._vx = 0.0  # [m/s] body frame
        self._vy = 0.0
        self._omega = 0.0  # [rad/s]

    # -- settings (from the menu) ---------------------------------------------------------------
    @property
    def speed_m_s(self) -> float:
        return self._speed_m_s

    @property
    def turn_rate_rad_s(self) -> float:
        return self._turn_rate_rad_s

    def _matching_turn_rate(self, speed_m_s: float) -> float:
        return self.limits.max_turn_rate_rad_s * speed_m_s / self.limits.max_speed_m_s

    def set_speed(self, speed_m_s: float) -> None:
        """Set the jog speed (and the matching turn rate); refuse one the robot may not do,
        leaving the speed as it was."""
        self._speed_m_s = check_jog_speed(self.limits, speed_m_s)
        self._turn_rate_rad_s = self._matching_turn_rate(speed_m_s)

    def set_turn_rate(self, turn_rate_rad_s: float) -> None:
        """Set the in-place rotation rate explicitly; refuse one above the robot's limit."""
        limit = self.limits.max_turn_rate_rad_s
        if not math.isfinite(turn_rate_rad_s) or turn_rate_rad_s <= 0:
            raise UsageError(f"jog turn rate must be a positive number, got {turn_rate_rad_s}")
        if turn_rate_rad_s > limit * (1 + 1e-12):
            raise UsageError(
                f"jog turn rate {math.degrees(turn_rate_rad_s):.1f} deg/s exceeds the robot's "
                f"limit {self.limits.max_turn_rate_deg_s} deg/s (limits.max_turn_rate_deg_s)"
            )
        self._turn_rate_rad_s = turn_rate_rad_s

    # -- commands -------------------------------------------------------------------------------
    def command(self, command: JogCommand) -> None:
        """A key press (or its repeat): new target, deadman restarted."""
        self._command = command
        self._velocity = None
        self._age_s = 0.0

    def command_velocity(self, twist: Twist) -> bool:
        """A velocity command: `twist` (body frame) is the target, within the robot's limits
        (limits.max_speed_m_s on the linear vector, limits.max_turn_rate on the yaw rate); True
        when it had to be clamped. Deadman restarted, ramps as for a key."""
        vx, vy, omega = twist.vx_m_s, twist.vy_m_s, twist.omega_rad_s
        clamped = False
        speed, limit = math.hypot(vx, vy), self.limits.max_speed_m_s
        if speed > limit:
            vx, vy = vx * limit / speed, vy * limit / speed
            clamped = True
        turn_limit = self.limits.max_turn_rate_rad_s
        if abs(omega) > turn_limit:
            omega = math.copysign(turn_limit, omega)
            clamped = True
        self.clamped += clamped
        self._command = JogCommand.STOP
        self._velocity = Twist(vx, vy, omega)
        self._age_s = 0.0
        return clamped

    def stop(self) -> None:
        """Ramp to rest (the STOP key)."""
        self.command(JogCommand.STOP)

    def halt(self) -> None:
        """Zero at once, no ramp (emergency stop, leaving jog mode)."""
        self._command = JogCommand.STOP
        self._velocity = None
        self._age_s = math.inf
        self._vx = self._vy = self._omega = 0.0

    def rest(self) -> None:
        """The ramp at rest, the command and its deadman kept: the next `step` ramps up from
        zero towards what is still asked (the wheels were held and landed meanwhile)."""
        self._vx = self._vy = self._omega = 0.0

    @property
    def active_command(self) -> JogCommand:
        """The command in force now (STOP once the deadman has expired)."""
        return self._command if self._age_s < self.deadman_s else JogCommand.STOP

    @property
    def asked(self) -> bool:
        """A command that moves the robot is in force (a direction, or a velocity not zero)."""
        if self._age_s >= self.deadman_s:
            return False
        v = self._velocity
        if v is not None:
            return bool(v.vx_m_s or v.vy_m_s or v.omega_rad_s)
        return self._command is not JogCommand.STOP

    @property
    def label(self) -> str:
        """What drives the jog, for the mode and the report: a direction, or `velocity`."""
        if self._velocity is not None and self._age_s < self.deadman_s:
            return "velocity"
        return self.active_command.name.lower()

    @property
    def twist(self) -> Twist:
        return Twist(self._vx, self._vy, self._omega)

    @property
    def at_rest(self) -> bool:
        return self._vx == 0.0 and self._vy == 0.0 and self._omega == 0.0

    def target(self) -> Twist:
        """The twist the ramp is heading for."""
        if self._velocity is not None:
            return self._velocity if self._age_s < self.deadman_s else Twist.zero()
        ux, uy, turn = self.active_command.value
        return Twist(ux * self._speed_m_s, uy * self._speed_m_s, turn * self._turn_rate_rad_s)

    def step(self, dt_s: float) -> Twist:
        """Advance `dt_s`: deadman, then acceleration-limited ramp toward the target."""
        if not math.isfinite(dt_s) or dt_s <= 0:
            return self.twist
        self._age_s += dt_s
        now = self.limiter.step(self.twist, self.target(), dt_s)
        self._vx, self._vy, self._omega = now.vx_m_s, now.vy_m_s, now.omega_rad_s
        return now
