"""`omnilab ros2` over real processes, seen from the ROS 2 side's Zenoh (issue 13, item 1).

No ROS 2 installation is reachable here, so a Zenoh session of the test stands where rmw_zenoh's
router would be (it listens; the bridge's ROS session connects to it) and looks at the bridge
as a ROS 2 node does: the liveliness tokens under @ros2_lv/0, the samples on 0/** with their
attachments, the CDR payloads decoded by rosbags into the values the platform reports. A
/cmd_vel publisher declared the way rmw_zenoh declares one (its token, its key, its attachment)
drives the simulated robot, and the jog's deadman stops it when the publisher falls silent.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh
import zenoh.ext
from integration.harness import Stack

from omnilab_app.launcher import free_port
from ros2_bridge.messages import TWIST, TYPESTORE, Twist, encode_twist
from ros2_bridge.rmw import (
    Attachment,
    NodeIdentity,
    QosProfile,
    TopicEndpoint,
    decode_attachment,
    encode_attachment,
    entity_gid,
    publisher_token,
    topic_keyexpr,
)

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from test_ros2_wire import JOINT_STATE_HASH, ODOMETRY_HASH, RANGE_HASH, TF_MESSAGE_HASH

pytestmark = pytest.mark.integration


class RosSide:
    """The ROS 2 side's meeting point (a listening Zenoh peer in place of rmw_zenohd), with
    every token and every sample the bridge puts there."""

    def __init__(self) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", f'["{self.endpoint}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.tokens: set[str] = set()
        self.samples: dict[str, list[tuple[bytes, Attachment]]] = {}
        self._lock = threading.Lock()
        self._tok = self.session.liveliness().declare_subscriber(
            "@ros2_lv/0/**", self._on_token, history=True
        )
        self._sub = self.session.declare_subscriber("0/**", self._on_sample)

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.tokens.add(str(sample.key_expr))
            else:
                self.tokens.discard(str(sample.key_expr))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        assert sample.attachment is not None, sample.key_expr  # rmw_zenoh attaches to every one
        attachment = decode_attachment(sample.attachment.to_bytes())
        with self._lock:
            key = str(sample.key_expr)
            self.samples.setdefault(key, []).append((sample.payload.to_bytes(), attachment))

    def token(self, pattern: str) -> str:
        with self._lock:
            found = [t for t in self.tokens if re.fullmatch(pattern, t)]
        assert len(found) == 1, (pattern, sorted(self.tokens))
        return found[0]

    def latest(self, key: str, ros_type: str) -> Any:
        with self._lock:
            payload = self.samples[key][-1][0]
        return TYPESTORE.deserialize_cdr(payload, ros_type)

    def close(self) -> None:
        self._sub.undeclare()
        self._tok.undeclare()
        self.session.close()


@pytest.fixture
def ros_side() -> Any:
    side = RosSide()
    try:
        yield side
    finally:
        side.close()


def start_bridge(stack: Stack, ros_side: RosSide) -> None:
    stack.group.start_omnilab("ros2", ["ros2", *stack.sets, "--router", ros_side.endpoint])


def key(topic: str, dds: str, type_hash: str) -> str:
    return f"0/{topic}/{dds}/{type_hash}"


ODOM_KEY = key("odom", "nav_msgs::msg::dds_::Odometry_", ODOMETRY_HASH)
TF_KEY = key("tf", "tf2_msgs::msg::dds_::TFMessage_", TF_MESSAGE_HASH)
JOINTS_KEY = key("joint_states", "sensor_msgs::msg::dds_::JointState_", JOINT_STATE_HASH)
TRUTH_KEY = key("ground_truth", "nav_msgs::msg::dds_::Odometry_", ODOMETRY_HASH)
SONAR0_KEY = key("sonar_0", "sensor_msgs::msg::dds_::Range_", RANGE_HASH)


@pytest.mark.timeout(150)
def test_the_bridge_is_an_ordinary_ros2_node_with_the_platforms_values(
    stack: Stack, ros_side: RosSide
) -> None:
    stack.up()
    x, y, heading = 0.75, -0.25, 0.6
    assert stack.client.set_pose(x, y, heading)["ok"]
    start_bridge(stack, ros_side)
    zid = r"[0-9a-f]{1,32}"
    # The node and its entities, in rmw_zenoh's token format (docs/design.md): domain 0, the
    # session's zid, node id 0, entity ids after it, kind, enclave '/', namespace '/', the node
    # name, then the mangled topic, the DDS type, the type hash and the QoS.
    stack.require(lambda: len(ros_side.tokens) >= 15, 30, f"the bridge's tokens: {ros_side.tokens}")
    node = ros_side.token(rf"@ros2_lv/0/{zid}/0/0/NN/%/%/omnilab")
    odom = ros_side.token(
        rf"@ros2_lv/0/{zid}/0/\d+/MP/%/%/omnilab/%odom/nav_msgs::msg::dds_::Odometry_/"
        rf"{ODOMETRY_HASH}/::,10:,:,:,,"
    )
    ros_side.token(
        rf"@ros2_lv/0/{zid}/0/\d+/MP/%/%/omnilab/%tf_static/tf2_msgs::msg::dds_::TFMessage_/"
        rf"{TF_MESSAGE_HASH}/:1:,1:,:,:,,"  # TRANSIENT_LOCAL, depth 1
    )
    ros_side.token(
        rf"@ros2_lv/0/{zid}/0/\d+/MP/%/%/omnilab/%sonar_0/sensor_msgs::msg::dds_::Range_/"
        rf"{RANGE_HASH}/2::,5:,:,:,,"  # BEST_EFFORT, depth 5: sensor data
    )
    ros_side.token(
        rf"@ros2_lv/0/{zid}/0/\d+/MS/%/%/omnilab/%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
        rf"{TWIST.type_hash}/::,10:,:,:,,"
    )
    assert node.split("/")[2] == odom.split("/")[2]  # one session
    wanted = (ODOM_KEY, TF_KEY, JOINTS_KEY, TRUTH_KEY, SONAR0_KEY)
    stack.require(
        lambda: all(len(ros_side.samples.get(k, [])) >= 5 for k in wanted),
        30,
        f"samples on every topic: { {k: len(v) for k, v in ros_side.samples.items()} }",
    )
    # Attachments: sequence numbers 1, 2, 3... per publisher, the system clock, the GID that
    # rmw_zenoh derives from the publisher's token (XXH3-128 of it).
    for k in wanted:
        atts = [a for _, a in ros_side.samples[k]]
        seqs = [a.sequence_number for a in atts]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), (k, seqs[:10])
        assert abs(atts[-1].source_timestamp_ns - time.time_ns()) < 5e9
        assert len({a.source_gid for a in atts}) == 1
    assert ros_side.samples[ODOM_KEY][-1][1].source_gid == entity_gid(odom)
    # /odom and /tf say the odometer's pose, at rest: what IPC-1 reports.
    report = stack.status()["pose"]
    assert (report["x"], report["y"], report["heading"]) == pytest.approx((x, y, heading))
    msg = ros_side.latest(ODOM_KEY, "nav_msgs/msg/Odometry")
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y) == pytest.approx((x, y), abs=1e-9)
    assert (q.z, q.w) == pytest.approx((math.sin(heading / 2), math.cos(heading / 2)), abs=1e-9)
    assert abs(msg.twist.twist.linear.x) < 1e-6  # at rest
    stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
    assert abs(stamp - time.time()) < 5.0  # the system clock, as ROS stamps are
    tf = ros_side.latest(TF_KEY, "tf2_msgs/msg/TFMessage").transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    assert (tf.transform.translation.x, tf.transform.translation.y) == pytest.approx((x, y))
    # /joint_states: the three wheels by name; /ground_truth: the world's own pose.
    joints = ros_side.latest(JOINTS_KEY, "sensor_msgs/msg/JointState")
    assert list(joints.name) == [w.name for w in stack.robot.wheels.wheel]
    truth = ros_side.latest(TRUTH_KEY, "nav_msgs/msg/Odometry")
    now = stack.truth.now
    assert (truth.pose.pose.position.x, truth.pose.pose.position.y) == pytest.approx(
        (now.x, now.y), abs=1e-6
    )
    # /sonar/0: an ultrasound Range with the robot's beam and limits.
    sonar = stack.robot.sonar
    rng = ros_side.latest(SONAR0_KEY, "sensor_msgs/msg/Range")
    assert (rng.radiation_type, rng.header.frame_id) == (0, "sonar_0")
    assert rng.field_of_view == pytest.approx(math.radians(sonar.beam_width_deg))
    assert (rng.min_range, rng.max_range) == pytest.approx((sonar.min_range_m, sonar.max_range_m))
    assert rng.range == math.inf or sonar.min_range_m <= rng.range <= sonar.max_range_m
    # /tf_static is TRANSIENT_LOCAL: a subscriber that comes late still gets it (rmw_zenoh's
    # advanced subscriber with history), one transform per sonar at its mount.
    static: list[Any] = []
    tf_static_key = key("tf_static", "tf2_msgs::msg::dds_::TFMessage_", TF_MESSAGE_HASH)
    late = zenoh.ext.declare_advanced_subscriber(
        ros_side.session,
        tf_static_key,
        lambda s: static.append(
            TYPESTORE.deserialize_cdr(s.payload.to_bytes(), "tf2_msgs/msg/TFMessage")
        ),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
    )
    try:
        stack.require(lambda: bool(static), 10, "the cached /tf_static")
    finally:
        late.undeclare()
    frames = {t.child_frame_id: t.transform.translation for t in static[0].transforms}
    for i, tr in enumerate(sonar.transducer):
        assert (frames[f"sonar_{i}"].x, frames[f"sonar_{i}"].y) == pytest.approx((tr.x_m, tr.y_m))


class CmdVelPublisher:
    """A /cmd_vel publisher as rmw_zenoh declares one: a token, the topic key, the attachment."""

    def __init__(self, session: zenoh.Session) -> None:
        zid = str(session.info.zid())
        node = NodeIdentity(0, zid, 0, "/", "teleop_twist_keyboard")
        endpoint = TopicEndpoint("/cmd_vel", TWIST.dds_name, TWIST.type_hash, QosProfile())
        token = publisher_token(node, 1, endpoint)
        self.gid = entity_gid(token)
        self.token = session.liveliness().declare_token(token)
        self.pub = session.declare_publisher(
            topic_keyexpr(0, "/cmd_vel", TWIST.dds_name, TWIST.type_hash)
        )
        self.seq = 0

    def send(self, twist: Twist) -> None:
        self.seq += 1
        att = encode_attachment(Attachment(self.seq, time.time_ns(), self.gid))
        self.pub.put(encode_twist(twist), attachment=att)

    def close(self) -> None:
        self.pub.undeclare()
        self.token.undeclare()


@pytest.mark.timeout(150)
def test_cmd_vel_drives_the_robot_within_its_limits_and_the_deadman_stops_it(
    stack: Stack, ros_side: RosSide
) -> None:
    stack.up(roles=("sim", "ipc1"))
    start_bridge(stack, ros_side)
    stack.require(
        lambda: any("/MS/" in t and "%cmd_vel" in t for t in ros_side.tokens), 30, "/cmd_vel"
    )
    lim = stack.robot.limits
    pub = CmdVelPublisher(ros_side.session)
    try:
        start = stack.truth.now
        # 0.2 m/s forward, at 10 Hz (teleop's rate with a held key) for 2 s: about 0.36 m
        # (0.2 s of ramp at 1 m/s^2, then 1.8 s at 0.2 m/s); the body frame is the world's here.
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            pub.send(Twist(linear_x_m_s=0.2))
            time.sleep(0.1)
        moved = stack.truth.now
        assert stack.status()["mode"] == "jog" and stack.status()["mode_reason"] == "velocity"
        assert 0.25 < moved.x - start.x < 0.45, (start, moved)
        assert abs(moved.y - start.y) < 0.02
        # Silent: the deadman (limits.jog_deadman_s) drops the target, the ramp brings it to
        # rest (0.2 s more), and Zenoh and the 50 Hz truth add well under half a second.
        silent = time.monotonic()
        stack.require(
            lambda: stack.truth.speed_m_s() < 0.005,
            lim.jog_deadman_s + 0.2 + 2.0,
            "the robot at rest after /cmd_vel fell silent",
        )
        assert time.monotonic() - silent >= lim.jog_deadman_s - 0.2  # not before the deadman
        # Beyond the limits: clamped to max_speed_m_s and counted, never refused. Unclamped, the
        # ramp (1 m/s^2) would be at 1.5 m/s after these 1.5 s; clamped it holds 0.8 m/s, within
        # the servo's tracking ripple at the ramp's end (20 %, as in the netbed's lurch bound;
        # 7 % seen on a loaded machine).
        for _ in range(15):
            pub.send(Twist(linear_x_m_s=-5.0))
            time.sleep(0.1)
        fast = max(math.hypot(t.vx, t.vy) for _, t in stack.truth.since(time.monotonic() - 1.0))
        assert fast <= lim.max_speed_m_s * 1.2, fast
        assert stack.status()["jog"]["velocity_clamps"] >= 10
    finally:
        pub.close()
