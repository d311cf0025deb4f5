"""The ROS 2 face's wire format, byte for byte, against sources that are not our code.

Expected values come from rmw_zenoh's docs/design.md (ros2/rmw_zenoh @ 2feea92b), rosidl-generated
type descriptions, xxHash's own sanity vectors, Zenoh's serializer and Foxglove's CDR writer
(mcap_ros2): each test names its source. Nothing here needs a network or ROS 2.
"""

from __future__ import annotations

import io
import math
import struct

import pytest
import zenoh
import zenoh.ext as zext
from mcap_ros2._cdr import CdrWriter, EncapsulationKind
from mcap_ros2._dynamic import serialize_dynamic
from rosbags.typesys import Stores, get_typestore

from ros2_bridge import messages, rmw
from ros2_bridge.messages import PlanarTransform, RadiationType, Twist
from ros2_bridge.rmw import (
    Attachment,
    Durability,
    EntityKind,
    History,
    NodeIdentity,
    QosProfile,
    Reliability,
    TopicEndpoint,
)

# --- Type hashes -----------------------------------------------------------------------------

# ros2/rmw_zenoh docs/design.md @ 2feea92b2e423b74ae2a4c0171c56ac851db45af, the `chatter` example.
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
# rosidl_generator_c output (`*__get_type_hash`) in hpmicro/hpm_sdk @ a52d08d1e9d2,
# middleware/microros/kilted/include/.../detail/{odometry,joint_state,range}__description.c.
# Kilted's and Jazzy's definitions of these types are the same (Range got `variance` in Jazzy),
# so their REP-2016 hashes are too.
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
RANGE_HASH = "RIHS01_b42b62562e93cbfe9d42b82fe5994dfa3d63d7d5c90a317981703f7388adff3a"
# `ros2 topic info -v /turtle1/cmd_vel` printed by ROS 2 (kagenokeiyou/ros-notes @ 6974a530,
# start/03-topic/01-introduction.md); also geometry_msgs__msg__Twist__EXPECTED_HASH in the
# odometry__description.c above.
TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
# ZettaScaleLabs/zenoh-ros-examples @ 1d7640ca, rmw_zenoh/zenoh_sub.cxx (the /tf token).
TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


def test_string_type_hash_is_design_md_literal() -> None:
    assert messages.STRING.type_hash == STRING_HASH
    assert messages.STRING.dds_name == "std_msgs::msg::dds_::String_"


@pytest.mark.parametrize(
    ("message_type", "type_hash", "dds_name"),
    [
        (messages.ODOMETRY, ODOMETRY_HASH, "nav_msgs::msg::dds_::Odometry_"),
        (messages.JOINT_STATE, JOINT_STATE_HASH, "sensor_msgs::msg::dds_::JointState_"),
        (messages.RANGE, RANGE_HASH, "sensor_msgs::msg::dds_::Range_"),
        (messages.TWIST, TWIST_HASH, "geometry_msgs::msg::dds_::Twist_"),
        (messages.TF_MESSAGE, TF_MESSAGE_HASH, "tf2_msgs::msg::dds_::TFMessage_"),
    ],
)
def test_type_hashes_match_rosidl_and_ros2(
    message_type: messages.MessageType, type_hash: str, dds_name: str
) -> None:
    assert message_type.type_hash == type_hash
    assert message_type.dds_name == dds_name


def test_unknown_type_and_bad_type_name_raise() -> None:
    with pytest.raises(ValueError, match="unknown ROS 2 Jazzy message type"):
        messages.message_type("nav_msgs/msg/NoSuchThing")
    with pytest.raises(ValueError, match="pkg/msg/Type"):
        rmw.dds_type_name("nav_msgs::Odometry")


# --- Topic key expressions (design.md, "Topic and Service name mapping") -----------------------


def test_topic_keyexprs_equal_design_md_examples() -> None:
    string = "std_msgs::msg::dds_::String_"
    assert rmw.topic_keyexpr(0, rmw.fully_qualified_name("/", "chatter"), string, STRING_HASH) == (
        "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )
    namespaced = rmw.fully_qualified_name("/robot1", "chatter")
    assert namespaced == "/robot1/chatter"
    assert rmw.topic_keyexpr(0, namespaced, string, STRING_HASH) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )
    add_two_ints = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"
    service = "example_interfaces::srv::dds_::AddTwoInts_"
    assert rmw.topic_keyexpr(2, "/add_two_ints", service, add_two_ints) == (
        "2/add_two_ints/example_interfaces::srv::dds_::AddTwoInts_/" + add_two_ints
    )


def test_odom_keyexpr_and_absolute_names_ignore_the_namespace() -> None:
    odom = rmw.topic_keyexpr(0, "/odom", messages.ODOMETRY.dds_name, messages.ODOMETRY.type_hash)
    assert odom == "0/odom/nav_msgs::msg::dds_::Odometry_/" + ODOMETRY_HASH
    assert rmw.fully_qualified_name("/robot1", "/tf") == "/tf"


@pytest.mark.parametrize("topic", ["odom", "/odom/", "//odom", "/9odom", "/od om", ""])
def test_topic_must_be_fully_qualified(topic: str) -> None:
    with pytest.raises(ValueError, match="fully qualified"):
        rmw.topic_keyexpr(0, topic, "std_msgs::msg::dds_::String_", STRING_HASH)


def test_keyexpr_rejects_bad_hash_type_and_domain() -> None:
    with pytest.raises(ValueError, match="RIHS01_"):
        rmw.topic_keyexpr(0, "/odom", "std_msgs::msg::dds_::String_", "RIHS01_abc")
    with pytest.raises(ValueError, match="DDS type name"):
        rmw.topic_keyexpr(0, "/odom", "std_msgs/msg/String", STRING_HASH)
    with pytest.raises(ValueError, match="domain_id"):
        rmw.topic_keyexpr(-1, "/odom", "std_msgs::msg::dds_::String_", STRING_HASH)


# --- Liveliness tokens (design.md, "Graph Cache" examples) -------------------------------------

LISTENER_ZID = "aac3178e146ba6f1fc6e6a4085e77f21"
TALKER_ZID = "8b20917502ee955ac4476e0266340d5c"
CHATTER = TopicEndpoint("/chatter", "std_msgs::msg::dds_::String_", STRING_HASH, QosProfile())


def test_node_token_equals_design_md_listener() -> None:
    listener = NodeIdentity(
        domain_id=2, zid=LISTENER_ZID, node_id=0, namespace="/", name="listener"
    )
    assert (
        rmw.node_token(listener)
        == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    )


def test_subscription_and_publisher_tokens_equal_design_md() -> None:
    listener = NodeIdentity(2, LISTENER_ZID, 0, "/", "listener")
    assert rmw.subscription_token(listener, 10, CHATTER) == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,10:,:,:,,"
    )
    talker = NodeIdentity(2, TALKER_ZID, 0, "/", "talker")
    depth_7 = TopicEndpoint("/chatter", CHATTER.dds_type, STRING_HASH, QosProfile(depth=7))
    assert rmw.publisher_token(talker, 10, depth_7) == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,7:,:,:,,"
    )


def test_transient_local_token_equals_zettascale_example() -> None:
    # ZettaScaleLabs/zenoh-ros-examples @ 1d7640ca, rmw_zenoh/zenoh_sub.cxx: /tf_static at
    # TRANSIENT_LOCAL depth 1 is ":1:,1:,:,:,,", /tf at depth 100 is "::,100:,:,:,,".
    node = NodeIdentity(0, LISTENER_ZID, 0, "/", "zenoh_sub")
    tf_type = "tf2_msgs::msg::dds_::TFMessage_"
    latched = QosProfile(durability=Durability.TRANSIENT_LOCAL, depth=1)
    tf_static = TopicEndpoint("/tf_static", tf_type, TF_MESSAGE_HASH, latched)
    assert rmw.subscription_token(node, 2, tf_static) == (
        f"@ros2_lv/0/{LISTENER_ZID}/0/2/MS/%/%/zenoh_sub/%tf_static/"
        f"tf2_msgs::msg::dds_::TFMessage_/{TF_MESSAGE_HASH}/:1:,1:,:,:,,"
    )
    tf = TopicEndpoint("/tf", tf_type, TF_MESSAGE_HASH, QosProfile(depth=100))
    assert rmw.subscription_token(node, 1, tf).endswith(
        "/%tf/" + tf_type + "/" + TF_MESSAGE_HASH + "/::,100:,:,:,,"
    )


def test_namespaced_publisher_token_mangles_every_slash() -> None:
    # design.md: "A mangled name is the name with each / characters replaced by %"; the namespace,
    # the enclave and the fully qualified topic are each mangled (liveliness_utils.cpp, Entity).
    node = NodeIdentity(0, LISTENER_ZID, 3, "/robot1", "omnilab_bridge")
    topic = rmw.fully_qualified_name(node.namespace, "odom")
    odom = TopicEndpoint(topic, messages.ODOMETRY.dds_name, messages.ODOMETRY.type_hash)
    assert rmw.node_token(node) == f"@ros2_lv/0/{LISTENER_ZID}/3/3/NN/%/%robot1/omnilab_bridge"
    assert rmw.publisher_token(node, 4, odom) == (
        f"@ros2_lv/0/{LISTENER_ZID}/3/4/MP/%/%robot1/omnilab_bridge/%robot1%odom/"
        f"nav_msgs::msg::dds_::Odometry_/{ODOMETRY_HASH}/::,10:,:,:,,"
    )


@pytest.mark.parametrize(
    ("qos", "expected"),
    [
        # liveliness_utils.cpp qos_to_keyexpr: a value equal to rmw_zenoh's default (qos.cpp:
        # RELIABLE, VOLATILE, KEEP_LAST, depth 42, infinite deadline/lifespan, AUTOMATIC) is
        # left empty; rmw/types.h: BEST_EFFORT = 2, TRANSIENT_LOCAL = 1, KEEP_ALL = 2.
        (QosProfile(Reliability.BEST_EFFORT, depth=5), "2::,5:,:,:,,"),
        (QosProfile(history=History.KEEP_ALL, depth=10), "::2,10:,:,:,,"),
        (QosProfile(depth=42), "::,:,:,:,,"),
        (QosProfile(depth=0), "::,:,:,:,,"),  # qos.cpp: depth 0 becomes 42
        (
            QosProfile(Reliability.BEST_EFFORT, Durability.TRANSIENT_LOCAL, History.KEEP_LAST, 1),
            "2:1:,1:,:,:,,",
        ),
    ],
)
def test_qos_keyexpr(qos: QosProfile, expected: str) -> None:
    assert rmw.qos_to_keyexpr(qos) == expected


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"zid": "AAC3"}, "zid"),
        ({"zid": "ab/cd"}, "zid"),
        ({"namespace": "robot1"}, "namespace"),
        ({"namespace": "/robot1/"}, "namespace"),
        ({"name": "my/node"}, "node name"),
        ({"name": ""}, "node name"),
        ({"enclave": ""}, "enclave"),
        ({"node_id": -1}, "node_id"),
    ],
)
def test_node_identity_rejects_what_would_break_the_token(
    kwargs: dict[str, object], message: str
) -> None:
    fields: dict[str, object] = {
        "domain_id": 0,
        "zid": LISTENER_ZID,
        "node_id": 0,
        "namespace": "/",
        "name": "listener",
    }
    fields.update(kwargs)
    with pytest.raises(ValueError, match=message):
        NodeIdentity(**fields)  # type: ignore[arg-type]


def test_entity_token_refuses_node_kind_and_negative_ids() -> None:
    node = NodeIdentity(0, LISTENER_ZID, 0, "/", "listener")
    with pytest.raises(ValueError, match="node_token"):
        rmw.entity_token(node, 1, EntityKind.NODE, CHATTER)
    with pytest.raises(ValueError, match="entity_id"):
        rmw.publisher_token(node, -1, CHATTER)
    with pytest.raises(ValueError, match="depth"):
        QosProfile(depth=-1)


# --- GID: XXH3-128 of the token (liveliness_utils.cpp, simplified_xxhash3.cpp) ------------------


def xxhash_sanity_buffer(length: int) -> bytes:
    """xxHash's XSUM_fillTestBuffer: byteGen = PRIME32; byte = byteGen >> 56; byteGen *= PRIME64."""
    byte_gen, out = 2654435761, bytearray()
    for _ in range(length):
        out.append(byte_gen >> 56)
        byte_gen = (byte_gen * 11400714785074694797) % 2**64
    return bytes(out)


# Cyan4973/xxHash cli/xsum_sanity_check.c @ 1d00c512, XSUM_testXXH128(sanityBuffer, len, seed 0):
# { low64, high64 }; the lengths cover every path (0-16, 17-128, 129-240, and the long loop).
XXH128_SEED0 = {
    0: (0x6001C324468D497F, 0x99AA06D3014798D8),
    1: (0xC44BDFF4074EECDB, 0xA6CD5E9392000F6A),
    6: (0x3E7039BDDA43CFC6, 0x082AFE0B8162D12A),
    12: (0x061A192713F69AD9, 0x6E3EFD8FC7802B18),
    24: (0x1E7044D28B1B901D, 0x0CE966E4678D3761),
    48: (0xF942219AED80F67B, 0xA002AC4E5478227E),
    81: (0x5E8BAFB9F95FB803, 0x4952F58181AB0042),
    222: (0xF1AEBD597CEC6B3A, 0x337E09641B948717),
    403: (0xCDEB804D65C6DEA4, 0x1B6DE21E332DD73D),
    512: (0x617E49599013CB6B, 0x18D2D110DCC9BCA1),
    2048: (0xDD59E2C3A5F038E0, 0xF736557FD47073A5),
    2240: (0x6E73A90539CF2948, 0xCCB134FBFA7CE49D),
    2367: (0xCB37AEB9E5D361ED, 0xE89C0F6FF369B427),
}


@pytest.mark.parametrize("length", sorted(XXH128_SEED0))
def test_xxh3_128_equals_xxhash_sanity_vectors(length: int) -> None:
    assert rmw.xxh3_128(xxhash_sanity_buffer(length)) == XXH128_SEED0[length]


def test_gid_is_low64_then_high64_little_endian() -> None:
    # liveliness_utils.cpp: memcpy(gid, &low64, 8); memcpy(gid + 8, &high64, 8) on a little-endian
    # host. For the empty string, XXH128 = { 0x6001C324468D497F, 0x99AA06D3014798D8 } (above).
    assert rmw.entity_gid("") == bytes.fromhex("7f498d4624c30160" + "d8984701d306aa99")
    # The same layout for a real token.
    token = rmw.node_token(NodeIdentity(0, LISTENER_ZID, 0, "/", "listener"))
    low64, high64 = rmw.xxh3_128(token.encode())
    assert rmw.entity_gid(token) == low64.to_bytes(8, "little") + high64.to_bytes(8, "little")


# --- Attachment (design.md, "Publishers"; attachment_helpers.cpp) ------------------------------

GID = bytes(range(16))


def test_attachment_layout_equals_design_md() -> None:
    # 8 bytes sequence number (int64 LE), 8 bytes source timestamp in ns (int64 LE),
    # 1 byte GID length (16), 16 bytes GID: 33 bytes.
    attachment = Attachment(1, 0x17F0A1B2C3D4E5F6, GID)
    expected = (
        bytes.fromhex("0100000000000000")
        + bytes.fromhex("f6e5d4c3b2a1f017")
        + bytes([16])
        + bytes(range(16))
    )
    assert rmw.encode_attachment(attachment) == expected
    assert rmw.decode_attachment(expected) == attachment


def test_attachment_equals_zenoh_serializer() -> None:
    # attachment_helpers.cpp serializes int64, int64, std::array<uint8_t, 16> with zenoh-ext's
    # Serializer; the same Rust serializer, through zenoh-python, must give the same bytes.
    attachment = Attachment(123456789, 1_734_567_890_123_456_789, rmw.entity_gid("x"))
    reference = zext.z_serialize(
        (
            zext.Int64(attachment.sequence_number),
            zext.Int64(attachment.source_timestamp_ns),
            [zext.UInt8(b) for b in attachment.source_gid],
        )
    ).to_bytes()
    assert rmw.encode_attachment(attachment) == reference
    seq, stamp_ns, gid = zext.z_deserialize(
        tuple[zext.Int64, zext.Int64, list[zext.UInt8]],
        zenoh.ZBytes(rmw.encode_attachment(attachment)),
    )
    assert (seq, stamp_ns, bytes(gid)) == (
        123456789,
        1_734_567_890_123_456_789,
        attachment.source_gid,
    )


def test_attachment_rejects_other_layouts_and_ranges() -> None:
    with pytest.raises(ValueError, match="33 bytes"):
        rmw.decode_attachment(bytes(32))
    # The layout before rmw_zenoh 0.2.4 (ros2/rmw_zenoh#605): string keys before each value.
    old = zext.z_serialize(
        ("sequence_number", zext.Int64(1), "source_timestamp", zext.Int64(2), "source_gid", GID)
    ).to_bytes()
    with pytest.raises(ValueError, match="33 bytes"):
        rmw.decode_attachment(old)
    bad_length = bytearray(rmw.encode_attachment(Attachment(1, 2, GID)))
    bad_length[16] = 15
    with pytest.raises(ValueError, match="GID length"):
        rmw.decode_attachment(bytes(bad_length))
    with pytest.raises(ValueError, match="source_gid"):
        Attachment(1, 2, bytes(24))
    with pytest.raises(ValueError, match="int64"):
        Attachment(2**63, 2, GID)


# --- CDR: rosbags against Foxglove's independent writer (mcap_ros2) ----------------------------

# The .msg definitions of ros2/common_interfaces, geometry2 and rcl_interfaces (Jazzy), comments
# dropped; the toplevel_type_raw_source strings of the rosidl-generated files above carry the same.
MSG = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/String": "string data",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/PoseWithCovariance": "Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "Vector3 linear\nVector3 angular",
    "geometry_msgs/TwistWithCovariance": "Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\nTransform transform"
    ),
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "sensor_msgs/Range": (
        "std_msgs/Header header\nuint8 ULTRASOUND=0\nuint8 INFRARED=1\nuint8 radiation_type\n"
        "float32 field_of_view\nfloat32 min_range\nfloat32 max_range\nfloat32 range\n"
        "float32 variance"
    ),
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort"
    ),
}


def mcap_encode(ros_type: str, message: dict[str, object], *dependencies: str) -> bytes:
    """Serialize with mcap_ros2's dynamic encoder from a concatenated definition (as in MCAP)."""
    package, _, name = ros_type.split("/")
    parts = [MSG[f"{package}/{name}"]]
    parts += [f"{'=' * 80}\nMSG: {dependency}\n{MSG[dependency]}" for dependency in dependencies]
    return serialize_dynamic(ros_type, "\n".join(parts))[ros_type](message)


def header(sec: int, nanosec: int, frame_id: str) -> dict[str, object]:
    return {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id}


def yaw(heading_rad: float) -> dict[str, float]:
    # A rotation by heading about z: (0, 0, sin(h/2), cos(h/2)).
    return {"x": 0.0, "y": 0.0, "z": math.sin(heading_rad / 2), "w": math.cos(heading_rad / 2)}


def test_twist_cdr_equals_hand_derived_bytes() -> None:
    # 00 01 00 00 (CDR little-endian, options 0), then linear x y z and angular x y z as float64 LE:
    # 1.0 = 3ff0000000000000, -2.0 = c000000000000000, 0.5 = 3fe0000000000000.
    expected = bytes.fromhex(
        "00010000"
        "000000000000f03f"
        "00000000000000c0"
        "0000000000000000"
        "0000000000000000"
        "0000000000000000"
        "000000000000e03f"
    )
    twist = Twist(linear_x_m_s=1.0, linear_y_m_s=-2.0, angular_z_rad_s=0.5)
    assert messages.encode_twist(twist) == expected
    assert messages.decode_twist(expected) == twist


def test_twist_cdr_equals_mcap_ros2() -> None:
    twist = Twist(0.25, -0.5, 0.0, 0.0, 0.0, 1.25)
    reference = mcap_encode(
        "geometry_msgs/msg/Twist",
        {"linear": {"x": 0.25, "y": -0.5, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 1.25}},
        "geometry_msgs/Vector3",
    )
    assert messages.encode_twist(twist) == reference


def test_odometry_cdr_equals_mcap_ros2() -> None:
    pose_covariance = [0.0] * 36
    pose_covariance[0] = pose_covariance[7] = 0.01
    pose_covariance[35] = 0.02
    ours = messages.encode_odometry(
        stamp_s=12.25,
        frame_id="odom",
        child_frame_id="base_link",
        x_m=1.5,
        y_m=-0.75,
        heading_rad=0.6,
        body_vx_m_s=0.3,
        body_vy_m_s=-0.1,
        omega_rad_s=0.2,
        pose_covariance=pose_covariance,
    )
    reference = mcap_encode(
        "nav_msgs/msg/Odometry",
        {
            "header": header(12, 250_000_000, "odom"),
            "child_frame_id": "base_link",
            "pose": {
                "pose": {"position": {"x": 1.5, "y": -0.75, "z": 0.0}, "orientation": yaw(0.6)},
                "covariance": pose_covariance,
            },
            "twist": {
                "twist": {
                    "linear": {"x": 0.3, "y": -0.1, "z": 0.0},
                    "angular": {"x": 0.0, "y": 0.0, "z": 0.2},
                },
                "covariance": [0.0] * 36,
            },
        },
        "std_msgs/Header",
        "geometry_msgs/PoseWithCovariance",
        "geometry_msgs/Pose",
        "geometry_msgs/Point",
        "geometry_msgs/Quaternion",
        "geometry_msgs/TwistWithCovariance",
        "geometry_msgs/Twist",
        "geometry_msgs/Vector3",
    )
    assert ours == reference


def test_tf_message_cdr_equals_mcap_ros2() -> None:
    transforms = [
        PlanarTransform("odom", "base_link", 1.0, 2.0, -0.4),
        PlanarTransform("base_link", "sonar_0", 0.12, 0.0, math.pi / 3, z_m=0.05),
    ]
    reference = mcap_encode(
        "tf2_msgs/msg/TFMessage",
        {
            "transforms": [
                {
                    "header": header(3, 5, "odom"),
                    "child_frame_id": "base_link",
                    "transform": {
                        "translation": {"x": 1.0, "y": 2.0, "z": 0.0},
                        "rotation": yaw(-0.4),
                    },
                },
                {
                    "header": header(3, 5, "base_link"),
                    "child_frame_id": "sonar_0",
                    "transform": {
                        "translation": {"x": 0.12, "y": 0.0, "z": 0.05},
                        "rotation": yaw(math.pi / 3),
                    },
                },
            ]
        },
        "geometry_msgs/TransformStamped",
        "std_msgs/Header",
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3",
        "geometry_msgs/Quaternion",
    )
    assert messages.encode_tf_message(3.000000005, transforms) == reference
    assert messages.encode_tf_message(0.0, []) == bytes.fromhex("0001000000000000")


def test_range_cdr_equals_mcap_ros2() -> None:
    ours = messages.encode_range(
        stamp_s=7.5,
        frame_id="sonar_2",
        range_m=1.25,
        min_range_m=0.02,
        max_range_m=4.0,
        field_of_view_rad=0.26,
        radiation_type=RadiationType.ULTRASOUND,
        variance_m2=0.0004,
    )
    reference = mcap_encode(
        "sensor_msgs/msg/Range",
        {
            "header": header(7, 500_000_000, "sonar_2"),
            "radiation_type": 0,
            "field_of_view": 0.26,
            "min_range": 0.02,
            "max_range": 4.0,
            "range": 1.25,
            "variance": 0.0004,
        },
        "std_msgs/Header",
    )
    assert ours == reference
    # REP-117: no echo within range is +inf.
    assert messages.encode_range(
        stamp_s=0.0,
        frame_id="s",
        range_m=math.inf,
        min_range_m=0.02,
        max_range_m=4.0,
        field_of_view_rad=0.26,
    ) == mcap_encode(
        "sensor_msgs/msg/Range",
        {
            "header": header(0, 0, "s"),
            "radiation_type": 0,
            "field_of_view": 0.26,
            "min_range": 0.02,
            "max_range": 4.0,
            "range": math.inf,
            "variance": 0.0,
        },
        "std_msgs/Header",
    )


def test_joint_state_cdr_equals_mcap_ros2() -> None:
    names = ["wheel_0", "wheel_1", "wheel_2"]
    ours = messages.encode_joint_state(
        stamp_s=2.0,
        names=names,
        positions_rad=[0.1, -2.5, 3.0],
        velocities_rad_s=[1.0, 0.0, -1.0],
    )
    reference = mcap_encode(
        "sensor_msgs/msg/JointState",
        {
            "header": header(2, 0, ""),
            "name": names,
            "position": [0.1, -2.5, 3.0],
            "velocity": [1.0, 0.0, -1.0],
            "effort": [],
        },
        "std_msgs/Header",
    )
    assert ours == reference


def test_string_cdr_equals_mcap_ros2_and_hand_bytes() -> None:
    # uint32 length 6 (5 chars + NUL), "hello", NUL.
    assert messages.encode_string("hello") == bytes.fromhex("000100000600000068656c6c6f00")
    assert messages.encode_string("omnilab") == mcap_encode(
        "std_msgs/msg/String", {"data": "omnilab"}
    )


def test_decode_twist_reads_big_endian_and_rejects_bad_input() -> None:
    # A big-endian Twist written by mcap_ros2's CdrWriter (00 00 00 00 header).
    out = io.BytesIO()
    writer = CdrWriter(out, EncapsulationKind.CDR_BE)
    for value in (0.5, 0.0, 0.0, 0.0, 0.0, -0.25):
        writer.write_float64(value)
    assert messages.decode_twist(out.getvalue()) == Twist(0.5, 0.0, 0.0, 0.0, 0.0, -0.25)
    with pytest.raises(ValueError, match="not a geometry_msgs/msg/Twist"):
        messages.decode_twist(b"\x00\x01\x00\x00" + bytes(8))
    with pytest.raises(ValueError, match="not a geometry_msgs/msg/Twist"):
        messages.decode_twist(b"garbage!")
    nan_twist = b"\x00\x01\x00\x00" + struct.pack("<6d", math.nan, 0, 0, 0, 0, 0)
    with pytest.raises(ValueError, match="linear_x_m_s is not finite"):
        messages.decode_twist(nan_twist)


def test_stamp_and_argument_checks() -> None:
    stamp = messages.stamp(1.5)
    assert (stamp.sec, stamp.nanosec) == (1, 500_000_000)
    stamp = messages.stamp(0.9999999999)  # rounds to the next whole second, not nanosec 1e9
    assert (stamp.sec, stamp.nanosec) == (1, 0)
    for bad in (-0.001, math.nan, math.inf, 2.0**31):
        with pytest.raises(ValueError, match="stamp_s"):
            messages.stamp(bad)
    with pytest.raises(ValueError, match="pose_covariance must have 36"):
        messages.encode_odometry(
            stamp_s=0.0,
            frame_id="odom",
            child_frame_id="base_link",
            x_m=0.0,
            y_m=0.0,
            heading_rad=0.0,
            body_vx_m_s=0.0,
            body_vy_m_s=0.0,
            omega_rad_s=0.0,
            pose_covariance=[0.0] * 9,
        )
    with pytest.raises(ValueError, match="velocities_rad_s has 2 values for 3"):
        messages.encode_joint_state(
            stamp_s=0.0, names=["a", "b", "c"], positions_rad=[0, 0, 0], velocities_rad_s=[0, 0]
        )
    with pytest.raises(ValueError, match="min_range_m"):
        messages.encode_range(
            stamp_s=0.0,
            frame_id="s",
            range_m=1.0,
            min_range_m=2.0,
            max_range_m=1.0,
            field_of_view_rad=0.1,
        )


def test_rosbags_store_is_jazzy() -> None:
    # The module's store is ROS 2 Jazzy's: Jazzy's Range has `variance` (not in Humble's).
    assert messages.TYPESTORE.fielddefs == get_typestore(Stores.ROS2_JAZZY).fielddefs
    assert "variance" in [
        name for name, _ in messages.TYPESTORE.fielddefs["sensor_msgs/msg/Range"][1]
    ]
