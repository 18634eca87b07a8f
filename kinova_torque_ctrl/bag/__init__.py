"""rosbag2-compatible MCAP bags: writing, reading, schema text and QoS metadata.

Layer rule: nothing here imports rclpy except ``rclpy.serialization`` (lazily, to turn
messages into CDR bytes and back). No ``rclpy.init``, no nodes.
"""

from .qos import (
    BEST_EFFORT_QOS,
    DURATION_INFINITE,
    RELIABLE_QOS,
    Duration,
    QosProfile,
    offered_qos_profiles_yaml,
    profiles_to_yaml,
)
from .reader import (
    BagError,
    BagInfo,
    BagMessage,
    TopicSummary,
    bag_info,
    message_class,
    read_messages,
)
from .schema import SchemaError, parse_msg_fields, schema_text, type_hash
from .writer import BagWriter, TopicInfo, message_type_name, rosbag2_metadata_yaml

__all__ = [
    "BEST_EFFORT_QOS",
    "DURATION_INFINITE",
    "RELIABLE_QOS",
    "BagError",
    "BagInfo",
    "BagMessage",
    "BagWriter",
    "Duration",
    "QosProfile",
    "SchemaError",
    "TopicInfo",
    "TopicSummary",
    "bag_info",
    "message_class",
    "message_type_name",
    "offered_qos_profiles_yaml",
    "parse_msg_fields",
    "profiles_to_yaml",
    "read_messages",
    "rosbag2_metadata_yaml",
    "schema_text",
    "type_hash",
]
