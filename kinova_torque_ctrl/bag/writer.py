"""A rosbag2-compatible MCAP writer (no rclpy node, no ``rclpy.init``).

The file follows rosbag2's MCAP conventions so that ``ros2 bag info/play``, Foxglove and the
``rosbags`` library open it:

- header profile ``ros2``;
- one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg`` (see :mod:`.schema`);
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML)
  and ``topic_type_hash`` (``RIHS01_...``);
- a metadata record ``rosbag2`` whose ``serialized_metadata`` is rosbag2's ``metadata.yaml``,
  written at :meth:`BagWriter.close` when the counts are known;
- a summary with statistics, chunk and message indexes (written by ``mcap.writer.Writer``).

Crash safety: messages are grouped in chunks of about ``chunk_size`` bytes and every record
goes straight to the operating system (no user-space buffer), so when the process dies (even
by SIGKILL) each chunk that was completed is on disk and :func:`.reader.read_messages` reads
them back. :meth:`BagWriter.flush` ends the current chunk early.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer

from .cdr import serialize
from .qos import RELIABLE_QOS, QosProfile, profiles_to_yaml
from .schema import normalize_type_name, schema_text, type_hash

__all__ = ["BagWriter", "TopicInfo", "message_type_name", "rosbag2_metadata_yaml"]

LIBRARY = "kinova_torque_ctrl.bag (mcap python writer)"
PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
METADATA_VERSION = 9  # rosbag2 in Jazzy
DEFAULT_CHUNK_SIZE = 128 * 1024

_COMPRESSION = {
    "none": CompressionType.NONE,
    "": CompressionType.NONE,
    "lz4": CompressionType.LZ4,
    "zstd": CompressionType.ZSTD,
}


@dataclass
class TopicInfo:
    """A topic registered in a bag.

    Attributes:
        name: The topic name, e.g. ``/joint_states``.
        type_name: ``pkg/msg/Type``.
        qos: The offered QoS profiles.
        type_hash: ``RIHS01_...`` (empty when unknown).
        channel_id: The MCAP channel id.
        message_count: Messages written so far.
    """

    name: str
    type_name: str
    qos: list[QosProfile]
    type_hash: str
    channel_id: int
    message_count: int = 0


def message_type_name(msg: Any) -> str:
    """``pkg/msg/Type`` of a generated ROS message object (or class)."""
    cls = msg if isinstance(msg, type) else type(msg)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or parts[1] not in ("msg", "srv", "action"):
        raise TypeError(f"{cls.__module__}.{cls.__name__} is not a generated ROS message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


class _DirectSink:
    """A file sink that hands every write to the OS at once (nothing lost on SIGKILL).

    ``mcap.writer.Writer`` wraps raw streams in a ``BufferedWriter``; this class is no
    ``RawIOBase`` so it is used as given. The writer builds whole records in memory and
    writes each batch in one call, so the system-call count stays low.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    @property
    def closed(self) -> bool:
        return self._fd < 0


def rosbag2_metadata_yaml(
    path: Path,
    topics: list[TopicInfo],
    start_ns: int,
    end_ns: int,
    message_count: int,
    compression_format: str = "",
) -> str:
    """rosbag2's ``metadata.yaml`` (``rosbag2_bagfile_information``, version 9) as text."""
    duration = max(0, end_ns - start_ns) if message_count else 0
    start = start_ns if message_count else 0
    info = {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": message_count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type_name,
                    "serialization_format": MESSAGE_ENCODING,
                    "offered_qos_profiles": [q.to_dict() for q in t.qos],
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        # MCAP chunk compression is internal to the file; rosbag2's own compression is off.
        "compression_format": compression_format,
        "compression_mode": "",
        "relative_file_paths": [path.name],
        "files": [
            {
                "path": path.name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": message_count,
            }
        ],
        "custom_data": {},
        "ros_distro": os.environ.get("ROS_DISTRO", "jazzy"),
    }
    return yaml.safe_dump(
        {"rosbag2_bagfile_information": info}, sort_keys=False, default_flow_style=False
    )


class BagWriter:
    """Write a rosbag2-compatible ``.mcap`` file.

    Example:
        >>> with BagWriter("run.mcap") as bag:                      # doctest: +SKIP
        ...     bag.add_topic("/joint_states", "sensor_msgs/msg/JointState", BEST_EFFORT_QOS)
        ...     bag.write("/joint_states", msg, log_time_ns=t_rx, publish_time_ns=t_tx)

    Args:
        path: The output file (parent folders are created). An existing file is replaced.
        chunk_size: Target uncompressed chunk size in bytes: the most a crash can lose.
        compression: ``"zstd"``, ``"lz4"`` or ``"none"`` (chunk compression).
        library: The MCAP header's library string.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        library: str = LIBRARY,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive; got {chunk_size}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._compression = compression if compression != "" else "none"
        self._sink = _DirectSink(self.path)
        self._writer = Writer(
            self._sink,  # type: ignore[arg-type]
            chunk_size=chunk_size,
            compression=_COMPRESSION[compression],
        )
        self._writer.start(profile=PROFILE, library=library)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, TopicInfo] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._count = 0
        self._closed = False

    # -- context manager -------------------------------------------------------------------
    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- properties ------------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._count

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """The registered topics by name (a copy)."""
        return dict(self._topics)

    # -- writing ---------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the bag is closed")

    def add_topic(
        self,
        name: str,
        type_name: str,
        qos: QosProfile | list[QosProfile] | None = None,
    ) -> TopicInfo:
        """Register a topic (and its type's schema, once per type).

        Registering the same topic again with the same type returns the existing entry.

        Args:
            name: The topic name.
            type_name: ``pkg/msg/Type`` (``pkg/Type`` is accepted and normalised).
            qos: The offered QoS profile(s); rclcpp's default (reliable, depth 10) if None.

        Raises:
            ValueError: if the topic exists with another type, or the bag is closed.
            SchemaError: if the type's definition cannot be found.
        """
        self._check_open()
        pkg, ns, tname = normalize_type_name(type_name)
        type_name = f"{pkg}/{ns}/{tname}"
        if name in self._topics:
            existing = self._topics[name]
            if existing.type_name != type_name:
                raise ValueError(
                    f"{self.path}: topic {name} already has type {existing.type_name}, "
                    f"not {type_name}"
                )
            return existing
        if qos is None:
            profiles = [RELIABLE_QOS]
        else:
            profiles = list(qos) if isinstance(qos, list) else [qos]
        thash = type_hash(type_name)
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=type_name,
                encoding=SCHEMA_ENCODING,
                data=schema_text(type_name).encode("utf-8"),
            )
            self._schemas[type_name] = schema_id
        channel_id = self._writer.register_channel(
            topic=name,
            message_encoding=MESSAGE_ENCODING,
            schema_id=schema_id,
            metadata={
                "offered_qos_profiles": profiles_to_yaml(profiles),
                "topic_type_hash": thash,
            },
        )
        info = TopicInfo(name, type_name, profiles, thash, channel_id)
        self._topics[name] = info
        return info

    def write_serialized(
        self,
        topic: str,
        cdr: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write one CDR-serialised message on a registered topic.

        Args:
            topic: A topic registered with :meth:`add_topic`.
            cdr: The serialised message (e.g. from a ``raw=True`` subscription).
            log_time_ns: Receive time, ns.
            publish_time_ns: Send time, ns (defaults to ``log_time_ns``).
        """
        self._check_open()
        info = self._topics.get(topic)
        if info is None:
            raise KeyError(f"{self.path}: topic {topic} is not registered; call add_topic first")
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise ValueError(f"{self.path}: timestamps must be >= 0 ns")
        self._writer.add_message(
            channel_id=info.channel_id,
            log_time=log_time_ns,
            data=bytes(cdr),
            publish_time=publish_time_ns,
            sequence=info.message_count,
        )
        info.message_count += 1
        self._count += 1
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def write(
        self,
        topic: str,
        msg: Any,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """Serialise a ROS message (exact-length CDR, see :mod:`.cdr`) and write it.

        An unregistered topic is registered with the message's type and the default QoS.

        Args:
            topic: The topic name.
            msg: A generated ROS message object.
            log_time_ns: Receive time, ns (the wall clock now if None).
            publish_time_ns: Send time, ns (defaults to ``log_time_ns``).
        """
        self._check_open()
        if topic not in self._topics:
            self.add_topic(topic, message_type_name(msg))
        if log_time_ns is None:
            log_time_ns = time.time_ns()
        self.write_serialized(topic, serialize(msg), log_time_ns, publish_time_ns)

    def flush(self, fsync: bool = False) -> None:
        """End the current chunk so that everything written so far survives a crash.

        Args:
            fsync: Also ask the OS to put the data on the disk (survives a power loss).
        """
        self._check_open()
        # mcap 1.6 has no public "end chunk" call; its private finaliser is what finish() uses.
        finalize = getattr(self._writer, "_Writer__finalize_chunk", None)
        if finalize is not None:
            finalize()
        if fsync:
            self._sink.fsync()

    def close(self) -> None:
        """Write the rosbag2 metadata, the summary and the footer; close the file.

        Calling it again does nothing.
        """
        if self._closed:
            return
        self._closed = True
        try:
            start = self._start_ns or 0
            self._writer.add_metadata(
                "rosbag2",
                {
                    "serialized_metadata": rosbag2_metadata_yaml(
                        self.path,
                        list(self._topics.values()),
                        start,
                        self._end_ns,
                        self._count,
                    )
                },
            )
            self._writer.finish()
        finally:
            self._sink.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return (
            f"BagWriter({str(self.path)!r}, {len(self._topics)} topics, "
            f"{self._count} msgs, {state})"
        )
