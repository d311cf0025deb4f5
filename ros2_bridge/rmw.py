"""rmw_zenoh's wire contract for ROS 2 Jazzy, as pure strings and bytes.

Release followed: rmw_zenoh_cpp of ROS 2 Jazzy, 0.2.4 and later (the jazzy branch; 0.2.5 is the
newest stored). 0.2.4 changed the attachment layout (ros2/rmw_zenoh#605, the backport of #601:
the "sequence_number"/"source_timestamp"/"source_gid" keys were dropped), so a Jazzy system older
than 0.2.4 cannot read these attachments. Sources (github.com/ros2/rmw_zenoh):

- docs/design.md @ 2feea92b2e423b74ae2a4c0171c56ac851db45af: key expressions, liveliness tokens,
  the attachment layout and their literal examples.
- rmw_zenoh_cpp/src/detail/liveliness_utils.cpp @ 3411fdec149fe0c932f24d4d79ef908eb81d7482:
  `TopicInfo` (topic key: `strip_slashes`), `Entity::Entity` (token field order, `mangle_name`,
  the GID as XXH3-128 of the token), `qos_to_keyexpr` (QoS string).
- rmw_zenoh_cpp/src/detail/qos.cpp @ 1322545421bb9f937c9e91bb0d1edceb2d52186f: rmw_zenoh's default
  QoS, whose values `qos_to_keyexpr` leaves out.
- rmw_zenoh_cpp/src/detail/attachment_helpers.cpp @ 534747dca92adf15e1b1b975123037ca278db5ba:
  int64, int64, std::array<uint8_t, 16> through zenoh::ext::Serializer, whose std::array is a
  sequence: a LEB128 length, then the elements (eclipse-zenoh/zenoh-cpp
  include/zenoh/api/ext/serialization.hxx @ 02ef3c1cfdf4eb2b8a104b26dbecbb10ef4b089e).
- rmw_zenoh_cpp/src/detail/simplified_xxhash3.cpp @ 5503ad8bad4bf50c4c7b48afbedd08dd99cb7050:
  XXH3-128, seed 0, default secret (computed here by the `xxhash` package).
- rmw_zenoh_cpp/CHANGELOG.rst and package.xml @ 3e3e370d4e29440ca367ec8465a247985f752656 (0.2.5):
  the Jazzy releases and the change of attachment format.

The stored liveliness_utils.cpp is not pinned to the jazzy branch (its commit's package.xml is not
stored); its token and QoS format is the one design.md documents and that Jazzy captures show, and
Jazzy's package.xml ships simplified_xxhash3, so the GID is derived the same way there.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from enum import Enum, IntEnum

import xxhash

ADMIN_SPACE = "@ros2_lv"  # a Zenoh hermetic chunk: `*` and `**` never match it
SLASH_REPLACEMENT = "%"  # rmw_zenoh's mangle_name: '/' -> '%', so a name is one key chunk
GID_SIZE_BYTES = 16  # RMW_GID_STORAGE_SIZE since Iron
ATTACHMENT_SIZE_BYTES = 8 + 8 + 1 + GID_SIZE_BYTES
RMW_ZENOH_DEFAULT_DEPTH = 42  # qos.cpp: depth 0 becomes 42, and 42 is left out of the QoS string

_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1
_NAME_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_FULLY_QUALIFIED = re.compile(rf"(/{_NAME_TOKEN})+")
_NAMESPACE = re.compile(rf"/|(/{_NAME_TOKEN})+")
_NODE_NAME = re.compile(_NAME_TOKEN)
_ZID = re.compile(r"[0-9a-f]{1,32}")
_TYPE_HASH = re.compile(r"RIHS01_[0-9a-f]{64}")
_ROS_TYPE = re.compile(r"([A-Za-z0-9_]+)/(msg|srv|action)/([A-Za-z0-9_]+)")
_DDS_TYPE = re.compile(r"[A-Za-z0-9_]+::(msg|srv|action)::dds_::[A-Za-z0-9_]+_")


class EntityKind(Enum):
    """The `<entity_kind>` field of a liveliness token."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE_SERVER = "SS"
    SERVICE_CLIENT = "SC"


# rmw/types.h enum values (SYSTEM_DEFAULT = 0 is left out: rmw_zenoh replaces it by its default
# before it writes the token, so a token never carries it).
class Reliability(IntEnum):
    """rmw_qos_reliability_policy_e."""

    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):
    """rmw_qos_durability_policy_e."""

    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):
    """rmw_qos_history_policy_e."""

    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True)
class QosProfile:
    """The QoS a token announces; deadline, lifespan and liveliness stay at rmw_zenoh's defaults.

    rmw_zenoh implements neither deadline nor lifespan and only AUTOMATIC liveliness with an
    infinite lease (design.md), so the bridge has nothing else to announce.
    """

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 10  # rclcpp's usual depth; 0 means rmw_zenoh's 42

    def __post_init__(self) -> None:
        if self.depth < 0:
            raise ValueError(f"QoS depth must be >= 0, got {self.depth}")


RMW_ZENOH_DEFAULT_QOS = QosProfile(
    Reliability.RELIABLE, Durability.VOLATILE, History.KEEP_LAST, RMW_ZENOH_DEFAULT_DEPTH
)


def qos_to_keyexpr(qos: QosProfile) -> str:
    """rmw_zenoh's compact QoS string: values equal to rmw_zenoh's default are left empty.

    `<rel>:<dur>:<hist>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<s>,<ns>`;
    e.g. the default QoS of depth 10 gives `::,10:,:,:,,` (design.md).
    """
    default = RMW_ZENOH_DEFAULT_QOS
    depth = qos.depth or RMW_ZENOH_DEFAULT_DEPTH

    def field(value: int, default_value: int) -> str:
        return "" if value == default_value else str(int(value))

    reliability = field(qos.reliability, default.reliability)
    durability = field(qos.durability, default.durability)
    history = field(qos.history, default.history) + "," + field(depth, default.depth)
    return f"{reliability}:{durability}:{history}:,:,:,,"


def mangle_name(name: str) -> str:
    """Replace each '/' by '%', as rmw_zenoh's mangle_name does, so a name is one key chunk."""
    return name.replace("/", SLASH_REPLACEMENT)


def dds_type_name(ros_type_name: str) -> str:
    """`nav_msgs/msg/Odometry` -> `nav_msgs::msg::dds_::Odometry_`: typesupport_fastrtps's name."""
    match = _ROS_TYPE.fullmatch(ros_type_name)
    if match is None:
        raise ValueError(f"ROS type name must look like pkg/msg/Type, got {ros_type_name!r}")
    package, kind, name = match.groups()
    return f"{package}::{kind}::dds_::{name}_"


def fully_qualified_name(namespace: str, name: str) -> str:
    """Resolve a topic name against a node namespace: `odom` in `/robot1` is `/robot1/odom`.

    An absolute name stays as it is; `~` and substitutions are not supported.
    """
    _check_namespace(namespace)
    if name.startswith("/"):
        resolved = name
    elif namespace == "/":
        resolved = "/" + name
    else:
        resolved = namespace + "/" + name
    _check_fully_qualified(resolved)
    return resolved


def topic_keyexpr(domain_id: int, topic: str, dds_type: str, type_hash: str) -> str:
    """The key a topic's samples are put on: `<domain>/<topic without leading '/'>/<type>/<hash>`.

    The topic's inner slashes stay (rmw_zenoh strips only the leading one), so a namespaced topic
    spans several chunks: `0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_...`.
    """
    _check_domain(domain_id)
    _check_fully_qualified(topic)
    _check_dds_type(dds_type)
    _check_type_hash(type_hash)
    return f"{domain_id}/{topic[1:]}/{dds_type}/{type_hash}"


@dataclass(frozen=True)
class NodeIdentity:
    """Who a token speaks for: the session and the node the entity belongs to."""

    domain_id: int
    zid: str  # the Zenoh session id, as Zenoh prints it (lowercase hex)
    node_id: int  # rmw_zenoh numbers nodes and entities from one counter per context
    namespace: str  # "/" or "/robot1"
    name: str
    enclave: str = "/"  # rcl's default enclave; mangled to "%"

    def __post_init__(self) -> None:
        _check_domain(self.domain_id)
        if _ZID.fullmatch(self.zid) is None:
            raise ValueError(f"zid must be 1-32 lowercase hex digits, got {self.zid!r}")
        _check_id("node_id", self.node_id)
        _check_namespace(self.namespace)
        if _NODE_NAME.fullmatch(self.name) is None:
            raise ValueError(f"node name must match {_NAME_TOKEN}, got {self.name!r}")
        if _NAMESPACE.fullmatch(self.enclave) is None:
            raise ValueError(f"enclave must be '/' or an absolute name, got {self.enclave!r}")


@dataclass(frozen=True)
class TopicEndpoint:
    """What a publisher or subscription token says about its topic."""

    topic: str  # fully qualified, e.g. "/odom"
    dds_type: str  # e.g. "nav_msgs::msg::dds_::Odometry_"
    type_hash: str  # "RIHS01_" + 64 hex digits
    qos: QosProfile = QosProfile()

    def __post_init__(self) -> None:
        _check_fully_qualified(self.topic)
        _check_dds_type(self.dds_type)
        _check_type_hash(self.type_hash)


def node_token(node: NodeIdentity) -> str:
    """The liveliness token of a node: its node id fills both the node and the entity field."""
    return "/".join(_node_fields(node, node.node_id, EntityKind.NODE))


def entity_token(
    node: NodeIdentity, entity_id: int, kind: EntityKind, endpoint: TopicEndpoint
) -> str:
    """The liveliness token of a publisher, subscription, service server or client."""
    if kind is EntityKind.NODE:
        raise ValueError("a node's token has no topic; use node_token")
    _check_id("entity_id", entity_id)
    fields = [
        *_node_fields(node, entity_id, kind),
        mangle_name(endpoint.topic),
        mangle_name(endpoint.dds_type),
        mangle_name(endpoint.type_hash),
        qos_to_keyexpr(endpoint.qos),
    ]
    return "/".join(fields)


def publisher_token(node: NodeIdentity, entity_id: int, endpoint: TopicEndpoint) -> str:
    """The `MP` token a ROS 2 graph counts as a publisher."""
    return entity_token(node, entity_id, EntityKind.PUBLISHER, endpoint)


def subscription_token(node: NodeIdentity, entity_id: int, endpoint: TopicEndpoint) -> str:
    """The `MS` token: without one, a ROS 2 publisher may see no subscriber and not publish."""
    return entity_token(node, entity_id, EntityKind.SUBSCRIPTION, endpoint)


def entity_gid(liveliness_token: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives an entity: XXH3-128 of its liveliness token.

    Laid out as rmw_zenoh's memcpy on a little-endian host lays it: low64 then high64, each
    little-endian. A ROS 2 subscriber reads it from each attachment as the publisher's GID.
    """
    low64, high64 = xxh3_128(liveliness_token.encode())
    return low64.to_bytes(8, "little") + high64.to_bytes(8, "little")


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample: the subscriber's message_info comes from it."""

    sequence_number: int  # int64; rmw_zenoh starts a publisher at 1 and adds 1 per message
    source_timestamp_ns: int  # int64, ns since the UNIX epoch (system clock)
    source_gid: bytes  # the publisher's 16-byte GID

    def __post_init__(self) -> None:
        for name in ("sequence_number", "source_timestamp_ns"):
            value = getattr(self, name)
            if not _INT64_MIN <= value <= _INT64_MAX:
                raise ValueError(f"{name} must fit in an int64, got {value}")
        if len(self.source_gid) != GID_SIZE_BYTES:
            raise ValueError(
                f"source_gid must be {GID_SIZE_BYTES} bytes, got {len(self.source_gid)}"
            )


_ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE_BYTES}s")


def encode_attachment(attachment: Attachment) -> bytes:
    """33 bytes: int64 LE sequence number, int64 LE timestamp, length 16 (one LEB128 byte), GID."""
    return _ATTACHMENT.pack(
        attachment.sequence_number,
        attachment.source_timestamp_ns,
        GID_SIZE_BYTES,
        bytes(attachment.source_gid),
    )


def decode_attachment(data: bytes) -> Attachment:
    """Read an attachment of rmw_zenoh >= 0.2.4; raise ValueError for any other layout."""
    if len(data) != ATTACHMENT_SIZE_BYTES:
        raise ValueError(f"attachment must be {ATTACHMENT_SIZE_BYTES} bytes, got {len(data)}")
    sequence_number, timestamp_ns, gid_size, gid = _ATTACHMENT.unpack(data)
    if gid_size != GID_SIZE_BYTES:
        raise ValueError(f"attachment GID length must be {GID_SIZE_BYTES}, got {gid_size}")
    return Attachment(sequence_number, timestamp_ns, gid)


def _node_fields(node: NodeIdentity, entity_id: int, kind: EntityKind) -> list[str]:
    return [
        ADMIN_SPACE,
        str(node.domain_id),
        node.zid,
        str(node.node_id),
        str(entity_id),
        kind.value,
        mangle_name(node.enclave),
        mangle_name(node.namespace),
        mangle_name(node.name),
    ]


def _check_domain(domain_id: int) -> None:
    if domain_id < 0:
        raise ValueError(f"domain_id must be >= 0, got {domain_id}")


def _check_id(name: str, value: int) -> None:
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")


def _check_namespace(namespace: str) -> None:
    if _NAMESPACE.fullmatch(namespace) is None:
        raise ValueError(f"namespace must be '/' or like '/robot1', got {namespace!r}")


def _check_fully_qualified(topic: str) -> None:
    if _FULLY_QUALIFIED.fullmatch(topic) is None:
        raise ValueError(f"topic must be fully qualified like '/robot1/odom', got {topic!r}")


def _check_dds_type(dds_type: str) -> None:
    if _DDS_TYPE.fullmatch(dds_type) is None:
        raise ValueError(f"DDS type name must look like pkg::msg::dds_::Type_, got {dds_type!r}")


def _check_type_hash(type_hash: str) -> None:
    if _TYPE_HASH.fullmatch(type_hash) is None:
        raise ValueError(f"type hash must be RIHS01_ and 64 hex digits, got {type_hash!r}")


def xxh3_128(data: bytes) -> tuple[int, int]:
    """XXH3-128 of `data` with seed 0 and the default secret (what rmw_zenoh's
    simplified_xxhash3.cpp computes), as (low64, high64), from the `xxhash` package."""
    value = xxhash.xxh3_128_intdigest(data)
    return value & 0xFFFF_FFFF_FFFF_FFFF, value >> 64
