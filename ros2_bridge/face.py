"""What the robot looks like to ROS 2, and what each platform record becomes (pure: no Zenoh).

`RosFace` holds the topic table (names under the robot's namespace, types, QoS) and turns the
platform's records (IPC-1's live odometry, wheels and scans, the world's truth; the same records
a recording holds) into CDR payloads, with stamps on the system clock as ROS expects:
`stamp = t + clock_offset_s`, the offset being wall time minus CLOCK_MONOTONIC on the machine of
IPC-1 and this bridge (docs/ECOSYSTEM.md says how far that holds across machines).

Choices a ROS user would ask about:
- /odom's twist is the body twist between two successive odometer poses (se2_log / dt): the
  odometer's own increments, not a second estimator. Its covariances are left zero: the
  odometer's error is not modelled here (slip dominates it and depends on the floor), so no
  honest number exists to put there; /ground_truth is there to measure the error.
- /sonar_<i> is a sensor_msgs/Range per transducer (frame sonar_<i>), ULTRASOUND, with the beam
  width as its field of view; a scan without an echo in range says +inf (REP 117: nothing
  detected).
- /cmd_vel is the robot's body frame (x forward, y left, z up), as ros2_controllers' omni and
  diff drives take it; only linear.x, linear.y and angular.z move a planar robot.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from omnilab.geometry import Pose2D, se2_log
from omnilab.robot import Robot
from ros2_bridge.messages import (
    JOINT_STATE,
    ODOMETRY,
    RANGE,
    TF_MESSAGE,
    TWIST,
    MessageType,
    PlanarTransform,
    encode_joint_state,
    encode_odometry,
    encode_range,
    encode_tf_message,
)
from ros2_bridge.rmw import Durability, QosProfile, Reliability, fully_qualified_name

RELIABLE = QosProfile(Reliability.RELIABLE, depth=10)
TF_QOS = QosProfile(Reliability.RELIABLE, depth=100)  # tf2_ros's TransformBroadcaster
TF_STATIC_QOS = QosProfile(Reliability.RELIABLE, Durability.TRANSIENT_LOCAL, depth=1)
SENSOR_QOS = QosProfile(Reliability.BEST_EFFORT, depth=5)  # rclcpp's SensorDataQoS


@dataclass(frozen=True)
class RosTopic:
    """One topic of the face: its fully qualified name, type and QoS."""

    name: str
    type: MessageType
    qos: QosProfile


class RosFace:
    """The topic table of one robot and the conversions into it."""

    def __init__(self, robot: Robot, clock_offset_s: float = 0.0):
        self.robot = robot
        cfg = robot.ros2
        self.clock_offset_s = clock_offset_s
        ns = cfg.namespace

        def topic(name: str, kind: MessageType, qos: QosProfile) -> RosTopic:
            return RosTopic(fully_qualified_name(ns, name), kind, qos)

        n = len(robot.sonar.transducer)
        self.odom = topic("odom", ODOMETRY, RELIABLE)
        self.tf = topic("tf", TF_MESSAGE, TF_QOS)
        self.tf_static = topic("tf_static", TF_MESSAGE, TF_STATIC_QOS)
        self.joint_states = topic("joint_states", JOINT_STATE, RELIABLE)
        self.ground_truth = topic("ground_truth", ODOMETRY, RELIABLE)
        # /sonar_<i>, not /sonar/<i>: a ROS name's token may not begin with a digit
        self.sonar = [topic(f"sonar_{i}", RANGE, SENSOR_QOS) for i in range(n)]
        self.cmd_vel = topic("cmd_vel", TWIST, RELIABLE)
        self.publishers = [
            self.odom,
            self.tf,
            self.tf_static,
            self.joint_states,
            self.ground_truth,
            *self.sonar,
        ]
        self.subscriptions = [self.cmd_vel]
        self.wheel_names = [w.name for w in robot.wheels.wheel]
        self.sonar_frames = [f"sonar_{i}" for i in range(n)]
        self._last_odom: tuple[float, Pose2D] | None = None

    def stamp_s(self, t_s: float) -> float:
        """A record's time (CLOCK_MONOTONIC) on the system clock, as ROS stamps are."""
        return t_s + self.clock_offset_s

    # -- records -> messages --------------------------------------------------------------------
    def odometry(self, record: Mapping[str, Any]) -> list[tuple[RosTopic, bytes]]:
        """An /odometry record -> /odom and the odom -> base_link transform on /tf."""
        t = float(record["t"])
        pose = Pose2D(float(record["x"]), float(record["y"]), float(record["heading"]))
        vx = vy = omega = 0.0
        last = self._last_odom
        if last is not None and t > last[0]:
            dt = t - last[0]
            dx, dy, dtheta = se2_log(last[1], pose)  # body frame of the earlier pose
            vx, vy, omega = dx / dt, dy / dt, dtheta / dt
        self._last_odom = (t, pose)
        cfg = self.robot.ros2
        stamp = self.stamp_s(t)
        odom = encode_odometry(
            stamp_s=stamp,
            frame_id=cfg.odom_frame,
            child_frame_id=cfg.base_frame,
            x_m=pose.x_m,
            y_m=pose.y_m,
            heading_rad=pose.heading_rad,
            body_vx_m_s=vx,
            body_vy_m_s=vy,
            omega_rad_s=omega,
        )
        tf = encode_tf_message(
            stamp,
            [PlanarTransform(cfg.odom_frame, cfg.base_frame, pose.x_m, pose.y_m, pose.heading_rad)],
        )
        return [(self.odom, odom), (self.tf, tf)]

    def truth(self, record: Mapping[str, Any]) -> list[tuple[RosTopic, bytes]]:
        """A /truth record (the world's pose and world-frame velocity) -> /ground_truth."""
        cfg = self.robot.ros2
        h = float(record["heading"])
        vx_w, vy_w = float(record["vx"]), float(record["vy"])
        # nav_msgs/Odometry's twist is in the child frame: the world velocity turned into the body
        body_vx = math.cos(h) * vx_w + math.sin(h) * vy_w
        body_vy = -math.sin(h) * vx_w + math.cos(h) * vy_w
        msg = encode_odometry(
            stamp_s=self.stamp_s(float(record["t"])),
            frame_id=cfg.world_frame,
            child_frame_id=cfg.base_frame,
            x_m=float(record["x"]),
            y_m=float(record["y"]),
            heading_rad=h,
            body_vx_m_s=body_vx,
            body_vy_m_s=body_vy,
            omega_rad_s=float(record["omega"]),
        )
        return [(self.ground_truth, msg)]

    def wheels(self, record: Mapping[str, Any]) -> list[tuple[RosTopic, bytes]]:
        """A /wheels record -> /joint_states (wheel angles and speeds, by wheel name)."""
        msg = encode_joint_state(
            stamp_s=self.stamp_s(float(record["t"])),
            names=self.wheel_names,
            positions_rad=[float(q) for q in record["position_rad"]],
            velocities_rad_s=[float(w) for w in record["velocity_rad_s"]],
        )
        return [(self.joint_states, msg)]

    def scan(self, record: Mapping[str, Any]) -> list[tuple[RosTopic, bytes]]:
        """A /sonar record -> one sensor_msgs/Range per transducer."""
        sonar = self.robot.sonar
        fov = math.radians(sonar.beam_width_deg)
        stamp = self.stamp_s(float(record["t"]))
        ranges: Sequence[float | None] = record.get("ranges_m", [])
        valid: Sequence[bool] = record.get("valid", [])
        out = []
        for i, topic in enumerate(self.sonar):
            r = ranges[i] if i < len(ranges) else None
            echo = i < len(valid) and bool(valid[i]) and r is not None and math.isfinite(r)
            out.append(
                (
                    topic,
                    encode_range(
                        stamp_s=stamp,
                        frame_id=self.sonar_frames[i],
                        range_m=float(r) if echo and r is not None else math.inf,
                        min_range_m=sonar.min_range_m,
                        max_range_m=sonar.max_range_m,
                        field_of_view_rad=fov,
                    ),
                )
            )
        return out

    def static_transforms(self, stamp_s: float) -> bytes:
        """/tf_static: base_link -> each sonar's frame, at its mount, looking along its axis."""
        base = self.robot.ros2.base_frame
        transforms = [
            PlanarTransform(base, frame, tr.x_m, tr.y_m, tr.angle_rad)
            for frame, tr in zip(self.sonar_frames, self.robot.sonar.transducer, strict=True)
        ]
        return encode_tf_message(stamp_s, transforms)
