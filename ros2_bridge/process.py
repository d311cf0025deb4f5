"""`omnilab ros2`: the robot as a ROS 2 (Jazzy, rmw_zenoh) node, on two Zenoh sessions.

One session is the platform's (process `ros2`, network.ros2): it subscribes to IPC-1's live
odometry, wheels and scans and to the world's truth, and sends IPC-1 velocity commands. The other
is the ROS side's: a peer that connects to the ROS 2 system's Zenoh router (`ros2.router`,
rmw_zenoh's tcp/localhost:7447 by default) and there is an ordinary rmw_zenoh node, named
`ros2.node_name` under `ros2.namespace`: a node token, one token per publisher and subscription,
samples on rmw_zenoh's key expressions with its attachment (ros2_bridge/rmw.py), CDR payloads
(ros2_bridge/messages.py). Publishers are Zenoh advanced publishers as rmw_zenoh declares them:
/tf_static, TRANSIENT_LOCAL, keeps its last sample for late subscribers.

A platform source is subscribed only while some ROS subscriber matches a topic it feeds (Zenoh's
matching status of our publishers), so the bridge costs the platform nothing while nobody in the
ROS graph listens. /cmd_vel samples go to IPC-1 from one worker thread, newest first (a Zenoh
callback never waits on a query); IPC-1's jog deadman stops the robot when they stop coming.
"""

from __future__ import annotations

import contextlib
import json
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping
from typing import IO, Any

import zenoh
import zenoh.ext

from link.client import Ipc1Client
from link.keys import Keys
from link.live import decode_record, source_key
from link.session import DemandedSubscriptions, open_session
from omnilab.robot import Robot
from omnilab.runtime import wait_for_stop
from ros2_bridge.face import RosFace, RosTopic
from ros2_bridge.messages import decode_twist
from ros2_bridge.rmw import (
    Attachment,
    Durability,
    NodeIdentity,
    Reliability,
    TopicEndpoint,
    encode_attachment,
    entity_gid,
    node_token,
    publisher_token,
    subscription_token,
    topic_keyexpr,
)

HEARTBEAT_S = 0.5  # rmw_zenoh's sample-miss heartbeat for RELIABLE + TRANSIENT_LOCAL publishers
CMD_TIMEOUT_S = 1.0  # a velocity command's reply; the next sample replaces a late one anyway


def ros_session_config(robot: Robot) -> zenoh.Config:
    """A peer that reaches the ROS graph through its router, as rmw_zenoh's nodes do by
    default (multicast scouting off, the router named); it listens nowhere."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps([]))
    router = robot.ros2.router
    conf.insert_json5("connect/endpoints", json.dumps([router] if router else []))
    conf.insert_json5("connect/timeout_ms", json.dumps({"peer": -1, "client": 0}))
    conf.insert_json5("connect/exit_on_failure", json.dumps({"peer": False, "client": False}))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    return conf


class _Publisher:
    """One topic's advanced publisher, its token, its GID and its sequence numbers.

    `put` may be called from several Zenoh threads at once (a source's callbacks are not
    serialized across transports), so a lock makes numbering and sending one step: a ROS
    subscriber sees the numbers in order, as rmw_zenoh's own publishers send them."""

    def __init__(self, session: zenoh.Session, node: NodeIdentity, entity_id: int, topic: RosTopic):
        endpoint = TopicEndpoint(topic.name, topic.type.dds_name, topic.type.type_hash, topic.qos)
        self.topic = topic
        self.key = topic_keyexpr(node.domain_id, topic.name, endpoint.dds_type, endpoint.type_hash)
        self.token_key = publisher_token(node, entity_id, endpoint)
        self.gid = entity_gid(self.token_key)
        self.sequence = 0
        self._put_lock = threading.Lock()
        reliable = topic.qos.reliability is Reliability.RELIABLE
        reliability = zenoh.Reliability.RELIABLE if reliable else zenoh.Reliability.BEST_EFFORT
        self.pub: Any
        self.listener: Any = None
        if topic.qos.durability is Durability.TRANSIENT_LOCAL:
            # As rmw_zenoh: an advanced publisher that caches `depth` samples for late joiners
            # and announces itself, with sporadic heartbeats when RELIABLE. Always "matched": a
            # late subscriber gets the cached sample, so it is published whoever listens now.
            heartbeat = zenoh.ext.MissDetectionConfig(
                heartbeat=None, sporadic_heartbeat=HEARTBEAT_S
            )
            self.pub = zenoh.ext.declare_advanced_publisher(
                session,
                self.key,
                congestion_control=zenoh.CongestionControl.DROP,
                reliability=reliability,
                cache=zenoh.ext.CacheConfig(max(1, topic.qos.depth)),
                publisher_detection=True,
                sample_miss_detection=heartbeat if reliable else None,
            )
            self.matched = True
        else:
            # rmw_zenoh's advanced publisher with its default options (no cache, no detection,
            # no heartbeat) puts plain samples; a plain publisher does the same and tells whether
            # any subscriber matches, which is what gates the platform's sources.
            self.pub = session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.DROP, reliability=reliability
            )
            self.matched = False
        self.token = session.liveliness().declare_token(self.token_key)

    def watch(self, on_change: Callable[[], None]) -> None:
        """Call `on_change` whenever a subscriber starts or stops matching (volatile topics)."""
        if isinstance(self.pub, zenoh.Publisher):

            def on_status(status: zenoh.MatchingStatus) -> None:
                self.matched = bool(status.matching)
                on_change()

            self.listener = self.pub.declare_matching_listener(on_status)

    def put(self, payload: bytes) -> None:
        with self._put_lock:
            self.sequence += 1  # rmw_zenoh: the first sample is 1
            attachment = encode_attachment(Attachment(self.sequence, time.time_ns(), self.gid))
            self.pub.put(payload, attachment=attachment)

    def close(self) -> None:
        if self.listener is not None:
            self.listener.undeclare()
        self.token.undeclare()
        self.pub.undeclare()


class Ros2Bridge:
    """The node, its publishers and subscription, and the platform subscriptions they need."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.keys = Keys.of(robot.network)
        self.face = RosFace(robot, clock_offset_s=time.time() - time.monotonic())
        self.platform = open_session(robot.network, "ros2")
        self.ros = zenoh.open(ros_session_config(robot))
        cfg = robot.ros2
        zid = str(self.ros.info.zid())
        self.node = NodeIdentity(cfg.domain_id, zid, 0, cfg.namespace, cfg.node_name)
        self.node_token = self.ros.liveliness().declare_token(node_token(self.node))
        self.publishers: dict[str, _Publisher] = {}
        for i, topic in enumerate(self.face.publishers, start=1):
            self.publishers[topic.name] = _Publisher(self.ros, self.node, i, topic)
        cmd = self.face.cmd_vel
        cmd_endpoint = TopicEndpoint(cmd.name, cmd.type.dds_name, cmd.type.type_hash, cmd.qos)
        entity = len(self.face.publishers) + 1
        self.cmd_token = self.ros.liveliness().declare_token(
            subscription_token(self.node, entity, cmd_endpoint)
        )
        cmd_key = topic_keyexpr(cfg.domain_id, cmd.name, cmd.type.dds_name, cmd.type.type_hash)
        self.cmd_sub = self.ros.declare_subscriber(cmd_key, self._on_cmd_vel)
        self.counts = {"cmd_vel": 0, "cmd_vel_bad": 0, "cmd_refused": 0, "published": 0}
        self.client = Ipc1Client(self.platform, self.keys)
        self._cmds: queue.Queue[tuple[float, float, float] | None] = queue.Queue(maxsize=1)
        self.sources = DemandedSubscriptions(self.platform, self._handlers())
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._send_commands, daemon=True)
        self._worker.start()
        for pub in self.publishers.values():
            pub.watch(self._update_sources)
        self.publishers[self.face.tf_static.name].put(self.face.static_transforms(time.time()))
        self.token = self.platform.liveliness().declare_token(self.keys.alive("ros2"))

    # -- demand: a platform source while a ROS subscriber wants what it feeds --------------------
    def _wanted(self) -> set[str]:
        f = self.face
        feeds = {
            "odometry": (f.odom.name, f.tf.name),
            "wheels": (f.joint_states.name,),
            "sonar": tuple(t.name for t in f.sonar),
            "truth": (f.ground_truth.name,),
        }
        matched = {name for name, pub in self.publishers.items() if pub.matched}
        return {source for source, topics in feeds.items() if matched & set(topics)}

    def _handlers(self) -> dict[str, tuple[str, Callable[[zenoh.Sample], None]]]:
        f = self.face
        convert = {"odometry": f.odometry, "wheels": f.wheels, "sonar": f.scan, "truth": f.truth}
        return {
            name: (source_key(self.keys, name), self._source(name, fn))
            for name, fn in convert.items()
        }

    def _source(
        self, name: str, convert: Callable[[Mapping[str, Any]], list[tuple[RosTopic, bytes]]]
    ) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            record = decode_record(name, sample.payload.to_bytes())
            if record is None:
                return
            try:
                self._publish(convert(record))
            except (ValueError, KeyError, TypeError):
                return  # a record without what the message needs is dropped; the next comes

        return on_sample

    def _update_sources(self) -> None:
        self.sources.want(self._wanted())

    # -- platform -> ROS ------------------------------------------------------------------------
    def _publish(self, messages: list[tuple[RosTopic, bytes]]) -> None:
        for topic, payload in messages:
            pub = self.publishers[topic.name]
            if pub.matched:
                pub.put(payload)
                self.counts["published"] += 1

    # -- ROS -> platform ------------------------------------------------------------------------
    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        try:
            twist = decode_twist(sample.payload.to_bytes())
        except ValueError:
            self.counts["cmd_vel_bad"] += 1
            return
        self.counts["cmd_vel"] += 1
        command = (twist.linear_x_m_s, twist.linear_y_m_s, twist.angular_z_rad_s)
        # Keep only the newest: a command waiting behind a slow reply is stale. (Full: the worker
        # took one meanwhile and another came; this one is dropped.)
        with contextlib.suppress(queue.Empty):
            self._cmds.get_nowait()
        with contextlib.suppress(queue.Full):
            self._cmds.put_nowait(command)

    def _send_commands(self) -> None:
        while not self._stop.is_set():
            try:
                command = self._cmds.get(timeout=0.2)
            except queue.Empty:
                continue
            if command is None:
                return
            try:
                reply = self.client.velocity(*command)
            except Exception:  # IPC-1 away: the deadman holds the robot; the next one retries
                reply = {"ok": False}
            if not reply.get("ok"):
                self.counts["cmd_refused"] += 1

    def close(self) -> None:
        self._stop.set()
        self._worker.join(timeout=2.0)
        self.sources.close()
        self.cmd_sub.undeclare()
        self.cmd_token.undeclare()
        for pub in self.publishers.values():
            pub.close()
        self.node_token.undeclare()
        self.token.undeclare()
        self.client.close()
        self.ros.close()
        self.platform.close()


def run_ros2(robot: Robot, *, duration_s: float | None = None, out: IO[str] | None = None) -> int:
    """Bridge until SIGINT/SIGTERM (or `duration_s`)."""
    bridge = Ros2Bridge(robot)
    try:
        cfg = robot.ros2
        print(
            f"[ros2] node {cfg.namespace.rstrip('/')}/{cfg.node_name} on domain {cfg.domain_id} "
            f"via the router at {cfg.router or '(none)'}: "
            f"{len(bridge.publishers)} publishers, /cmd_vel subscribed (rmw_zenoh, ROS 2 Jazzy)",
            file=out or sys.stdout,
            flush=True,
        )
        wait_for_stop(duration_s)
    finally:
        bridge.close()
        # what it did, for its log: samples published, /cmd_vel taken, bad, refused by IPC-1
        print(f"[ros2] stopped: {json.dumps(bridge.counts)}", file=out or sys.stdout, flush=True)
    return 0
