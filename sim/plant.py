"""The robot plant and its room: one pymunk body pushed by three tyre forces, static obstacles.

The body's velocity is never set: each wheel pushes with a traction force at its contact point
along its drive direction (free along its rollers), computed from the slip between the wheel's rim
speed and the body's velocity there, and limited by friction mu m g / n. So a robot driven into a
wall stops at the wall, its wheels slip and its motors draw stall current, as a real one does.
Plain class, no Zenoh: the world process and the virtual-clock run both call `step`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import pymunk

from link.bus import DriveState, Truth
from omnilab.robot import Robot
from sim.chipmunk import body_calls, settled
from sim.motor import DriveTrain, MotorParams
from sim.worldfile import Box, Circle, Event, Shape, Wall, World

ROBOT_CATEGORY = 0b1  # the robot's own shape; sonar rays mask it out
OBSTACLE_CATEGORY = 0b10


def _wrap(angle_rad: float) -> float:
    """Wrap to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


@dataclass
class _Obstacle:
    shape: Shape
    body: pymunk.Body
    pm: pymunk.Shape


class Plant:
    """Robot + room. `set_duties`, then `step(dt)`; read encoders, currents and the truth."""

    def __init__(self, robot: Robot, world: World):
        self.robot = robot
        self.world = world
        self.t = 0.0  # world time [s]
        phys = world.physics
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        self.space.collision_slop = phys.collision_slop_m
        self.space.iterations = 20
        self.n = robot.wheel_count
        self.substeps = phys.substeps
        self.tyre_stiffness = phys.tyre_stiffness_n_s_m
        self.drag_n_s_m = phys.drag_n_s_m
        self.drag_n_m_s = phys.drag_n_m_s
        # Each wheel carries an equal share of the weight: traction limit mu m g / n.
        self.traction_limit_n = (
            robot.wheels.friction_coefficient * robot.body.mass_kg * phys.gravity_m_s2 / self.n
        )
        self.wheel_pos = [tuple(map(float, p)) for p in robot.wheel_positions_m]
        self.wheel_dir = [tuple(map(float, d)) for d in robot.wheel_directions]
        # (index, contact point, drive direction) of each wheel, for step's inner loop
        self._wheels = [(i, self.wheel_pos[i], self.wheel_dir[i]) for i in range(self.n)]
        self.drive = DriveTrain(MotorParams.from_robot(robot), self.n)
        self.traction_n = [0.0] * self.n
        self.slip_m_s = [0.0] * self.n  # rim speed minus body speed at the contact, along d_i

        self.body = pymunk.Body(robot.body.mass_kg, robot.body.inertia_kg_m2)
        self.body.position = (world.start.x_m, world.start.y_m)
        self.body.angle = math.radians(world.start.heading_deg)
        self.robot_shape = pymunk.Circle(self.body, robot.body.radius_m)
        self.robot_shape.friction = phys.wall_friction
        self.robot_shape.elasticity = 0.0
        self.robot_shape.filter = pymunk.ShapeFilter(categories=ROBOT_CATEGORY)
        self.space.add(self.body, self.robot_shape)
        self._calls = body_calls(self.body, self.space)  # the substep's reads and writes

        self.obstacles: dict[str, _Obstacle] = {}
        for shape in world.shapes:
            self.add(shape)
        self._events = list(world.events_in_order())
        self._events_t0 = 0.0  # world time the file's event times count from [s]
        self.events_applied: list[tuple[float, Event]] = []  # (world time applied, event)
        self.edit_errors = 0

    # -- the room -----------------------------------------------------------------------------
    def add(self, shape: Shape) -> None:
        """Add a static obstacle. Raises KeyError if the id exists."""
        if shape.id in self.obstacles:
            raise KeyError(f"obstacle '{shape.id}' exists already")
        body = pymunk.Body(body_type=pymunk.Body.STATIC)
        pm: pymunk.Shape
        if isinstance(shape, Wall):
            mid = ((shape.a_m[0] + shape.b_m[0]) / 2, (shape.a_m[1] + shape.b_m[1]) / 2)
            body.position = mid
            a = (shape.a_m[0] - mid[0], shape.a_m[1] - mid[1])
            b = (shape.b_m[0] - mid[0], shape.b_m[1] - mid[1])
            pm = pymunk.Segment(body, a, b, shape.thickness_m / 2)
        elif isinstance(shape, Box):
            body.position = shape.center_m
            body.angle = math.radians(shape.angle_deg)
            pm = pymunk.Poly.create_box(body, shape.size_m)
        else:
            body.position = shape.center_m
            pm = pymunk.Circle(body, shape.radius_m)
        pm.friction = 1.0
        pm.elasticity = 0.0
        pm.filter = pymunk.ShapeFilter(categories=OBSTACLE_CATEGORY)
        self.space.add(body, pm)
        self.obstacles[shape.id] = _Obstacle(shape=shape, body=body, pm=pm)

    def remove(self, ident: str) -> None:
        """Remove an obstacle. Raises KeyError if there is none of that id."""
        ob = self.obstacles.pop(ident, None)
        if ob is None:
            raise KeyError(f"no obstacle '{ident}'")
        self.space.remove(ob.pm, ob.body)

    def move(self, ident: str, to_m: Sequence[float], angle_deg: float | None = None) -> None:
        """Move an obstacle's centre (a wall's midpoint) to `to_m`, optionally turning a box."""
        ob = self.obstacles.get(ident)
        if ob is None:
            raise KeyError(f"no obstacle '{ident}'")
        x, y = float(to_m[0]), float(to_m[1])
        shape = ob.shape
        new: Shape
        if isinstance(shape, Wall):
            mx = (shape.a_m[0] + shape.b_m[0]) / 2
            my = (shape.a_m[1] + shape.b_m[1]) / 2
            dx, dy = x - mx, y - my
            new = dataclasses.replace(
                shape,
                a_m=(shape.a_m[0] + dx, shape.a_m[1] + dy),
                b_m=(shape.b_m[0] + dx, shape.b_m[1] + dy),
            )
        elif isinstance(shape, Box):
            angle = shape.angle_deg if angle_deg is None else angle_deg
            new = dataclasses.replace(shape, center_m=(x, y), angle_deg=angle)
            ob.body.angle = math.radians(angle)
        else:
            new = dataclasses.replace(shape, center_m=(x, y))
        ob.body.position = (x, y)
        self.space.reindex_shapes_for_body(ob.body)
        ob.shape = new

    def apply_event(self, event: Event) -> None:
        if event.action == "add":
            assert event.shape is not None
            self.add(event.shape)
        elif event.action == "remove":
            self.remove(event.target)
        else:
            assert event.to_m is not None
            self.move(event.target, event.to_m, event.angle_deg)

    # -- the robot ------------------------------------------------------------------------------
    def push(self, jx_n_s: float, jy_n_s: float, j_omega_n_m_s: float = 0.0) -> None:
        """An impulse on the robot (a person shoving it), world frame."""
        self.body.apply_impulse_at_world_point((jx_n_s, jy_n_s), self.body.position)
        self.body.angular_velocity += j_omega_n_m_s / self.body.moment

    def place(self, x_m: float, y_m: float, heading_rad: float) -> None:
        """Put the robot somewhere, at rest (operator edit, not physics)."""
        self.body.position = (x_m, y_m)
        self.body.angle = heading_rad
        self.body.velocity = (0.0, 0.0)
        self.body.angular_velocity = 0.0
        self.space.reindex_shapes_for_body(self.body)

    def set_duties(self, duties: Sequence[float]) -> None:
        self.drive.set_duties(duties)

    def restart_events(self) -> None:
        """Play the world file's timed events again, counting from now.

        The room goes back to the file's obstacles (edits and applied events undone) and every
        event's `at` counts from the current world time, so an experiment's script starts with
        the mission rather than with the world process. The robot stays where it is.
        """
        for ident in list(self.obstacles):
            self.remove(ident)
        for shape in self.world.shapes:
            self.add(shape)
        self._events = list(self.world.events_in_order())
        self._events_t0 = self.t

    def _apply_due_events(self) -> None:
        while self._events and self._events_t0 + self._events[0].at <= self.t + 1e-9:
            event = self._events.pop(0)
            try:
                self.apply_event(event)
            except KeyError:  # an edit removed what the file's event expected: count, go on
                self.edit_errors += 1
            self.events_applied.append((self.t, event))

    def step(self, dt: float) -> None:
        """Advance the world by dt [s]: due events, then `substeps` tyre/motor/pymunk steps."""
        self._apply_due_events()
        h = dt / self.substeps
        k_tyre, f_max = self.tyre_stiffness, self.traction_limit_n
        drive = self.drive
        radius = drive.p.wheel_radius_m
        h_over_j = h / drive.p.inertia_kg_m2
        # Implicit tyre-wheel coupling: F = k (R w_new - u), w_new = w + (tau_m - F R) h / J
        # solved for F (below), so the stiff tyre never rings on the light wheel; the body side
        # (pymunk) stays explicit, stable while k_eff (1/m + l^2 n / I) h < 1 (docs/SIM.md).
        soften = 1.0 / (1.0 + k_tyre * radius * radius * h_over_j)
        drag_v, drag_w = self.drag_n_s_m, self.drag_n_m_s
        # The drive train's state and constants as locals, its torque and its Euler step written
        # out (DriveTrain.motor_torque_nm and .advance, the same operations in the same order:
        # the results are bit for bit theirs): it runs per wheel per substep.
        p = drive.p
        speed, angle_rad, current_a = drive.speed_rad_s, drive.angle_rad, drive.current_a
        voltage_v, torque_gain = drive._voltage_v, drive._torque_gain
        gear, k_motor, r_ohm = p.gear_ratio, p.torque_constant_nm_a, p.resistance_ohm
        limit_a, b_visc, inertia = p.current_limit_a, p.viscous_friction_nm_s, p.inertia_kg_m2
        slip, traction = self.slip_m_s, self.traction_n
        # The body's state and the step by chipmunk's own calls (sim/chipmunk.py): the same
        # values as pymunk's properties, without a Python wrapper around each.
        calls = self._calls
        handle = calls.body
        get_angle, get_velocity, get_omega = calls.angle, calls.velocity, calls.angular_velocity
        set_force, set_torque = calls.set_force, calls.set_torque
        if settled(self.space):  # nothing for `Space.step`'s bookkeeping: the C step alone
            step, space = calls.step, calls.space
        else:  # an event added or removed something this period
            step, space = pymunk.Space.step, self.space
        for _ in range(self.substeps):
            angle = get_angle(handle)
            c, s = math.cos(angle), math.sin(angle)
            velocity = get_velocity(handle)
            vwx, vwy = velocity.x, velocity.y
            omega = get_omega(handle)
            vbx = c * vwx + s * vwy  # body velocity in the body frame
            vby = -s * vwx + c * vwy
            fx = fy = torque = 0.0  # net tyre force (body frame) and moment on the body
            for i, (rx, ry), (dx, dy) in self._wheels:
                # contact-point velocity along the drive direction: d . (v + omega x r)
                u = dx * (vbx - omega * ry) + dy * (vby + omega * rx)
                # motor torque at the wheel (sim/motor.py), the amplifier's current limit
                # by comparisons (`not <=` gives the limit for NaN, as min did)
                w_motor = gear * speed[i]
                current = (voltage_v[i] - k_motor * w_motor) / r_ohm
                if not current <= limit_a:
                    current = limit_a
                elif current < -limit_a:
                    current = -limit_a
                current_a[i] = current
                tau_m = torque_gain * (k_motor * current - b_visc * w_motor)
                force = k_tyre * (radius * (speed[i] + tau_m * h_over_j) - u) * soften
                # friction limit, as max(-f, min(f, force)) (NaN gives f, as min did), cheaper
                if not force <= f_max:
                    force = f_max
                elif force < -f_max:
                    force = -f_max
                w = speed[i] + (tau_m - force * radius) / inertia * h  # DriveTrain.advance
                speed[i] = w
                angle_rad[i] += w * h
                slip[i] = w * radius - u
                traction[i] = force
                fx += force * dx
                fy += force * dy
                torque += rx * force * dy - ry * force * dx
            # world-frame force at the centre: tyres (rotated) minus the floor's drag
            set_force(handle, (c * fx - s * fy - drag_v * vwx, s * fx + c * fy - drag_v * vwy))
            set_torque(handle, torque - drag_w * omega)
            step(space, h)
        self.t += dt

    # -- what can be observed ----------------------------------------------------------------------
    def truth(self) -> Truth:
        x, y = self.body.position
        vx, vy = self.body.velocity
        return Truth(
            t=self.t,
            x=float(x),
            y=float(y),
            heading=_wrap(self.body.angle),
            vx=float(vx),
            vy=float(vy),
            omega=float(self.body.angular_velocity),
        )

    def body_twist(self) -> tuple[float, float, float]:
        """(vx, vy, omega) in the body frame [m/s, m/s, rad/s]."""
        c, s = math.cos(self.body.angle), math.sin(self.body.angle)
        vwx, vwy = self.body.velocity
        return (c * vwx + s * vwy, -s * vwx + c * vwy, float(self.body.angular_velocity))

    def drive_state(self, seq: int, cmd_seq: int, watchdog: bool) -> DriveState:
        return DriveState(
            seq=seq,
            cmd_seq=cmd_seq,
            t=self.t,
            counts=self.drive.encoder_counts(),
            currents_a=tuple(self.drive.current_a),
            watchdog=watchdog,
        )

    def geometry(self) -> dict[str, Any]:
        """The room as JSON-ready data for maps (`sim/world`)."""
        shapes: list[dict[str, Any]] = []
        for ident, ob in self.obstacles.items():
            s = ob.shape
            item: dict[str, Any] = {"id": ident, "kind": s.kind}
            if isinstance(s, Wall):
                item.update(a_m=list(s.a_m), b_m=list(s.b_m), thickness_m=s.thickness_m)
            elif isinstance(s, Box):
                item.update(center_m=list(s.center_m), size_m=list(s.size_m), angle_deg=s.angle_deg)
            elif isinstance(s, Circle):
                item.update(center_m=list(s.center_m), radius_m=s.radius_m)
            shapes.append(item)
        bb = [math.inf, math.inf, -math.inf, -math.inf]
        for ob in self.obstacles.values():
            box = ob.pm.cache_bb()
            bb = [
                min(bb[0], box.left),
                min(bb[1], box.bottom),
                max(bb[2], box.right),
                max(bb[3], box.top),
            ]
        if not self.obstacles:
            bb = [-1.0, -1.0, 1.0, 1.0]
        return {
            "name": self.world.name,
            "t": self.t,
            "robot": {"radius_m": self.robot.body.radius_m},
            "bounds_m": bb,
            "shapes": shapes,
        }
