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
    ReadReport,
    TopicSummary,
    bag_info,
    decode,
    message_class,
    read_messages,
)
from .schema import SchemaError, parse_msg_fields, schema_text, type_hash
from .writer import (
    BagExistsError,
    BagWriteError,
    BagWriter,
    TopicInfo,
    bag_custom_data,
    check_bag_dir,
    check_bag_name,
    message_type_name,
    rosbag2_metadata_yaml,
    run_description,
)

__all__ = [
    "BEST_EFFORT_QOS",
    "DURATION_INFINITE",
    "RELIABLE_QOS",
    "BagError",
    "BagExistsError",
    "BagInfo",
    "BagMessage",
    "BagWriteError",
    "BagWriter",
    "Duration",
    "QosProfile",
    "ReadReport",
    "SchemaError",
    "TopicInfo",
    "TopicSummary",
    "bag_custom_data",
    "bag_info",
    "check_bag_dir",
    "check_bag_name",
    "decode",
    "message_class",
    "message_type_name",
    "offered_qos_profiles_yaml",
    "parse_msg_fields",
    "profiles_to_yaml",
    "read_messages",
    "rosbag2_metadata_yaml",
    "run_description",
    "schema_text",
    "type_hash",
]
