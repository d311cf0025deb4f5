"""The ROS 2 (Jazzy) messages the bridge publishes, as CDR bytes, with their names and type hashes.

Built and serialized with rosbags' ROS2_JAZZY typestore, so no CDR is written by hand here. Each
payload is little-endian CDR with its 4-byte encapsulation header (00 01 00 00), the bytes
rmw_zenoh puts on Zenoh. The RIHS01 type hash comes from rosbags' `Typestore.hash_rihs01` (REP-2016
over the type description), the DDS name from `rmw.dds_type_name`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.stores import ros2_jazzy as jazzy

from ros2_bridge.rmw import dds_type_name

# The Jazzy store's message classes, under short names.
Time = jazzy.builtin_interfaces__msg__Time
Point = jazzy.geometry_msgs__msg__Point
Pose = jazzy.geometry_msgs__msg__Pose
PoseWithCovariance = jazzy.geometry_msgs__msg__PoseWithCovariance
Quaternion = jazzy.geometry_msgs__msg__Quaternion
Transform = jazzy.geometry_msgs__msg__Transform
TransformStamped = jazzy.geometry_msgs__msg__TransformStamped
RosTwist = jazzy.geometry_msgs__msg__Twist
TwistWithCovariance = jazzy.geometry_msgs__msg__TwistWithCovariance
Vector3 = jazzy.geometry_msgs__msg__Vector3
Odometry = jazzy.nav_msgs__msg__Odometry
JointState = jazzy.sensor_msgs__msg__JointState
Range = jazzy.sensor_msgs__msg__Range
Header = jazzy.std_msgs__msg__Header
RosString = jazzy.std_msgs__msg__String
TFMessage = jazzy.tf2_msgs__msg__TFMessage

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_INT32_MAX = 2**31 - 1
_COVARIANCE_SIZE = 36  # 6x6, row-major (x, y, z, rot x, rot y, rot z)


@dataclass(frozen=True)
class MessageType:
    """A ROS 2 type as the graph names it, as DDS names it, and its RIHS01 hash."""

    name: str  # "nav_msgs/msg/Odometry"
    dds_name: str  # "nav_msgs::msg::dds_::Odometry_"
    type_hash: str  # "RIHS01_..."


def message_type(name: str) -> MessageType:
    """The names and type hash of a type in the Jazzy typestore."""
    if name not in TYPESTORE.fielddefs:
        raise ValueError(f"unknown ROS 2 Jazzy message type {name!r}")
    return MessageType(name, dds_type_name(name), TYPESTORE.hash_rihs01(name))


ODOMETRY = message_type("nav_msgs/msg/Odometry")
TF_MESSAGE = message_type("tf2_msgs/msg/TFMessage")
RANGE = message_type("sensor_msgs/msg/Range")
JOINT_STATE = message_type("sensor_msgs/msg/JointState")
TWIST = message_type("geometry_msgs/msg/Twist")
STRING = message_type("std_msgs/msg/String")


class RadiationType(IntEnum):
    """sensor_msgs/msg/Range constants."""

    ULTRASOUND = 0
    INFRARED = 1


@dataclass(frozen=True)
class Twist:
    """geometry_msgs/msg/Twist in plain numbers; for /cmd_vel, in the robot's body frame."""

    linear_x_m_s: float = 0.0
    linear_y_m_s: float = 0.0
    linear_z_m_s: float = 0.0
    angular_x_rad_s: float = 0.0
    angular_y_rad_s: float = 0.0
    angular_z_rad_s: float = 0.0


@dataclass(frozen=True)
class PlanarTransform:
    """A parent -> child transform of the plane (a yaw about z), for /tf."""

    parent_frame_id: str
    child_frame_id: str
    x_m: float
    y_m: float
    heading_rad: float
    z_m: float = 0.0


def stamp(stamp_s: float) -> Time:
    """builtin_interfaces/Time from seconds, rounded to the nearest ns."""
    if not math.isfinite(stamp_s) or stamp_s < 0.0:
        raise ValueError(f"stamp_s must be finite and >= 0, got {stamp_s}")
    sec, nanosec = divmod(round(stamp_s * 1e9), 1_000_000_000)
    if sec > _INT32_MAX:
        raise ValueError(f"stamp_s must fit builtin_interfaces/Time's int32 sec, got {stamp_s}")
    return Time(sec=sec, nanosec=nanosec)


def encode_odometry(
    *,
    stamp_s: float,
    frame_id: str,
    child_frame_id: str,
    x_m: float,
    y_m: float,
    heading_rad: float,
    body_vx_m_s: float,
    body_vy_m_s: float,
    omega_rad_s: float,
    pose_covariance: Sequence[float] | None = None,
    twist_covariance: Sequence[float] | None = None,
) -> bytes:
    """nav_msgs/msg/Odometry of a planar pose; the twist is in child_frame_id, as the message says.

    Covariances are 6x6 row-major (x, y, z, rot x, rot y, rot z), zero when not given.
    """
    message = Odometry(
        header=_header(stamp_s, frame_id),
        child_frame_id=child_frame_id,
        pose=PoseWithCovariance(
            pose=Pose(position=Point(x=x_m, y=y_m, z=0.0), orientation=_yaw(heading_rad)),
            covariance=_covariance("pose_covariance", pose_covariance),
        ),
        twist=TwistWithCovariance(
            twist=_twist(
                Twist(
                    linear_x_m_s=body_vx_m_s, linear_y_m_s=body_vy_m_s, angular_z_rad_s=omega_rad_s
                )
            ),
            covariance=_covariance("twist_covariance", twist_covariance),
        ),
    )
    return _serialize(message, ODOMETRY)


def encode_tf_message(stamp_s: float, transforms: Sequence[PlanarTransform]) -> bytes:
    """tf2_msgs/msg/TFMessage with one TransformStamped per transform, all at one stamp."""
    message = TFMessage(
        transforms=[
            TransformStamped(
                header=_header(stamp_s, transform.parent_frame_id),
                child_frame_id=transform.child_frame_id,
                transform=Transform(
                    translation=Vector3(x=transform.x_m, y=transform.y_m, z=transform.z_m),
                    rotation=_yaw(transform.heading_rad),
                ),
            )
            for transform in transforms
        ]
    )
    return _serialize(message, TF_MESSAGE)


def encode_range(
    *,
    stamp_s: float,
    frame_id: str,
    range_m: float,
    min_range_m: float,
    max_range_m: float,
    field_of_view_rad: float,
    radiation_type: RadiationType = RadiationType.ULTRASOUND,
    variance_m2: float = 0.0,
) -> bytes:
    """sensor_msgs/msg/Range (Jazzy's, with variance); range_m may be +-inf as REP-117 allows."""
    if min_range_m > max_range_m:
        raise ValueError(f"min_range_m {min_range_m} must not exceed max_range_m {max_range_m}")
    message = Range(
        header=_header(stamp_s, frame_id),
        radiation_type=int(radiation_type),
        field_of_view=field_of_view_rad,
        min_range=min_range_m,
        max_range=max_range_m,
        range=range_m,
        variance=variance_m2,
    )
    return _serialize(message, RANGE)


def encode_joint_state(
    *,
    stamp_s: float,
    names: Sequence[str],
    positions_rad: Sequence[float],
    velocities_rad_s: Sequence[float] = (),
    efforts_n_m: Sequence[float] = (),
    frame_id: str = "",
) -> bytes:
    """sensor_msgs/msg/JointState: each array is as long as `names` or empty."""
    for field, values in (
        ("positions_rad", positions_rad),
        ("velocities_rad_s", velocities_rad_s),
        ("efforts_n_m", efforts_n_m),
    ):
        if len(values) not in (0, len(names)):
            raise ValueError(f"{field} has {len(values)} values for {len(names)} joint names")
    message = JointState(
        header=_header(stamp_s, frame_id),
        name=list(names),
        position=np.array(positions_rad, dtype=np.float64),
        velocity=np.array(velocities_rad_s, dtype=np.float64),
        effort=np.array(efforts_n_m, dtype=np.float64),
    )
    return _serialize(message, JOINT_STATE)


def encode_twist(twist: Twist) -> bytes:
    """geometry_msgs/msg/Twist: the 4-byte header and six float64."""
    return _serialize(_twist(twist), TWIST)


def decode_twist(data: bytes) -> Twist:
    """Read a geometry_msgs/msg/Twist off /cmd_vel; ValueError if malformed or not finite."""
    try:
        message = TYPESTORE.deserialize_cdr(data, TWIST.name)
    except SerdeError as error:
        raise ValueError(f"not a geometry_msgs/msg/Twist in CDR: {error}") from error
    if not isinstance(message, RosTwist):
        raise ValueError(f"CDR did not decode to a Twist but to {type(message).__name__}")
    twist = Twist(
        linear_x_m_s=message.linear.x,
        linear_y_m_s=message.linear.y,
        linear_z_m_s=message.linear.z,
        angular_x_rad_s=message.angular.x,
        angular_y_rad_s=message.angular.y,
        angular_z_rad_s=message.angular.z,
    )
    for name, value in vars(twist).items():
        if not math.isfinite(value):
            raise ValueError(f"Twist {name} is not finite: {value}")
    return twist


def encode_string(text: str) -> bytes:
    """std_msgs/msg/String."""
    return _serialize(RosString(data=text), STRING)


def _serialize(message: object, message_type: MessageType) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(message, message_type.name, little_endian=True))


def _header(stamp_s: float, frame_id: str) -> Header:
    return Header(stamp=stamp(stamp_s), frame_id=frame_id)


def _yaw(heading_rad: float) -> Quaternion:
    half_rad = 0.5 * heading_rad
    return Quaternion(x=0.0, y=0.0, z=math.sin(half_rad), w=math.cos(half_rad))


def _twist(twist: Twist) -> RosTwist:
    return RosTwist(
        linear=Vector3(x=twist.linear_x_m_s, y=twist.linear_y_m_s, z=twist.linear_z_m_s),
        angular=Vector3(x=twist.angular_x_rad_s, y=twist.angular_y_rad_s, z=twist.angular_z_rad_s),
    )


def _covariance(name: str, values: Sequence[float] | None) -> npt.NDArray[np.float64]:
    if values is None:
        return np.zeros(_COVARIANCE_SIZE, dtype=np.float64)
    if len(values) != _COVARIANCE_SIZE:
        raise ValueError(f"{name} must have {_COVARIANCE_SIZE} values (6x6), got {len(values)}")
    return np.array(values, dtype=np.float64)
