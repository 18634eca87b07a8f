"""Read rosbag2-style MCAP files back into ROS message objects (no rclpy node).

A complete file (with its summary and footer) is read through its indexes, in log-time
order. A truncated one (the recorder was killed, the disk filled up) has no summary: it is
then read as a stream, in file order, up to the first incomplete record, so every complete
chunk is recovered. :attr:`BagMessage` records carry the decoded message, its topic and type
and both timestamps.
"""

from __future__ import annotations

import importlib
import io
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from .schema import ensure_ament_prefix, normalize_type_name

__all__ = [
    "BagError",
    "BagInfo",
    "BagMessage",
    "TopicSummary",
    "bag_info",
    "message_class",
    "read_messages",
]

MAGIC = b"\x89MCAP0\r\n"
_KNOWN_SCHEMA_ENCODINGS = ("ros2msg", "ros2idl")
_MESSAGE_ENCODING = "cdr"
_MAX_RECORD = 1 << 32  # 4 GiB: anything longer is garbage


class BagError(ValueError):
    """A bag cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class BagMessage:
    """One message read from a bag.

    Attributes:
        topic: The topic name.
        type_name: ``pkg/msg/Type``.
        message: The decoded ROS message object (None when read with ``decode=False``).
        log_time_ns: Receive time, ns.
        publish_time_ns: Send time, ns.
        cdr: The serialised bytes as stored.
    """

    topic: str
    type_name: str
    message: Any
    log_time_ns: int
    publish_time_ns: int
    cdr: bytes = field(repr=False)


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag, as ``ros2 bag info`` lists it."""

    name: str
    type_name: str
    message_count: int
    serialization_format: str
    offered_qos_profiles: str
    type_hash: str


@dataclass(frozen=True)
class BagInfo:
    """What ``ros2 bag info`` prints.

    Attributes:
        path: The file.
        topics: The topics, in channel order.
        message_count: All messages.
        start_ns / end_ns: First and last log time (0 when empty).
        complete: False when the file was truncated (no summary: read by recovery).
        library: The MCAP header's library string.
    """

    path: Path
    topics: tuple[TopicSummary, ...]
    message_count: int
    start_ns: int
    end_ns: int
    complete: bool
    library: str = ""
    size_bytes: int = 0

    @property
    def duration_ns(self) -> int:
        """Last minus first log time."""
        return max(0, self.end_ns - self.start_ns)

    @property
    def duration_s(self) -> float:
        return self.duration_ns * 1e-9

    def topic(self, name: str) -> TopicSummary:
        """The summary of one topic (KeyError if absent)."""
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(name)

    def counts(self) -> dict[str, int]:
        """Message count per topic."""
        return {t.name: t.message_count for t in self.topics}

    def __str__(self) -> str:
        lines = [
            f"Files:             {self.path.name}",
            f"Bag size:          {self.size_bytes / 1024:.1f} KiB",
            "Storage id:        mcap",
            f"Duration:          {self.duration_s:.9f}s",
            f"Start:             {self.start_ns / 1e9:.9f}",
            f"End:               {self.end_ns / 1e9:.9f}",
            f"Messages:          {self.message_count}",
            f"Complete:          {'yes' if self.complete else 'no (truncated, recovered)'}",
        ]
        for i, t in enumerate(self.topics):
            head = "Topic information: " if i == 0 else "                   "
            lines.append(
                f"{head}Topic: {t.name} | Type: {t.type_name} | Count: {t.message_count}"
                f" | Serialization Format: {t.serialization_format}"
            )
        return "\n".join(lines)


# -- message classes -------------------------------------------------------------------------
_CLASS_CACHE: dict[str, type] = {}


def message_class(type_name: str) -> type:
    """Import the generated Python class of ``pkg/msg/Type``.

    Raises:
        BagError: if the type name is malformed or the class cannot be imported.
    """
    cls = _CLASS_CACHE.get(type_name)
    if cls is not None:
        return cls
    try:
        pkg, ns, name = normalize_type_name(type_name)
        ensure_ament_prefix()
        cls = getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (LookupError, ImportError, AttributeError) as exc:
        raise BagError(f"cannot import the message class of {type_name!r}: {exc}") from None
    _CLASS_CACHE[type_name] = cls
    return cls


def _deserialize(path: Path, topic: str, type_name: str, data: bytes, log_time: int) -> Any:
    from rclpy.serialization import deserialize_message  # pure serialisation helper

    cls = message_class(type_name)
    try:
        return deserialize_message(data, cls)
    except Exception as exc:
        raise BagError(
            f"{path}: message on {topic} at log time {log_time} ns does not decode as "
            f"{type_name}: {exc}"
        ) from None


# -- validation ------------------------------------------------------------------------------
def _open_checked(path: str | os.PathLike[str]) -> Path:
    p = Path(path)
    if not p.exists():
        raise BagError(f"{p}: no such file")
    if not p.is_file():
        raise BagError(f"{p}: not a regular file")
    with p.open("rb") as f:
        magic = f.read(len(MAGIC))
    if len(magic) == 0:
        raise BagError(f"{p}: empty file, not an MCAP file")
    if magic != MAGIC:
        raise BagError(f"{p}: not an MCAP file (bad magic {magic!r})")
    return p


def _check_header(path: Path, header: Header | None) -> None:
    if header is None:
        raise BagError(f"{path}: truncated MCAP file, no complete header record")
    if header.profile != "ros2":
        raise BagError(f"{path}: MCAP profile is {header.profile!r}, not 'ros2' (not a ROS 2 bag)")


def _check_channel(path: Path, channel: Channel, schemas: dict[int, Schema]) -> None:
    schema = schemas.get(channel.schema_id)
    if schema is None:
        raise BagError(
            f"{path}: channel {channel.topic} refers to unknown schema {channel.schema_id}"
        )
    if schema.encoding not in _KNOWN_SCHEMA_ENCODINGS:
        raise BagError(
            f"{path}: schema {schema.name!r} has encoding {schema.encoding!r}; "
            f"expected one of {', '.join(_KNOWN_SCHEMA_ENCODINGS)}"
        )
    if channel.message_encoding != _MESSAGE_ENCODING:
        raise BagError(
            f"{path}: channel {channel.topic} has message encoding "
            f"{channel.message_encoding!r}, not 'cdr'"
        )


# -- the stream (recovery) reader ------------------------------------------------------------
@dataclass
class _Scan:
    """What a sequential scan of the data section found."""

    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False  # reached the footer


def _records(path: Path, scan: _Scan) -> Iterator[Any]:
    """Yield the complete records of a possibly truncated file, chunks opened, in file order.

    Stops silently at the first record that is incomplete (or whose chunk fails its CRC):
    what follows a torn write cannot be trusted.
    """
    from mcap.data_stream import ReadDataStream

    with path.open("rb") as f:
        f.seek(len(MAGIC))
        while True:
            head = f.read(9)
            if len(head) < 9:
                return
            opcode, length = struct.unpack("<BQ", head)
            if length > _MAX_RECORD:
                return
            body = f.read(length)
            if len(body) < length:
                return
            if opcode == Opcode.FOOTER:
                scan.complete = True
                return
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.HEADER:
                    scan.header = Header.read(stream)
                    yield scan.header
                elif opcode == Opcode.SCHEMA:
                    yield Schema.read(stream)
                elif opcode == Opcode.CHANNEL:
                    yield Channel.read(stream)
                elif opcode == Opcode.MESSAGE:
                    yield Message.read(stream, length)
                elif opcode == Opcode.METADATA:
                    yield Metadata.read(stream)
                elif opcode == Opcode.CHUNK:
                    # CRC-checked: a chunk torn by a crash or a bad disk ends the recovery.
                    yield from breakup_chunk(Chunk.read(stream), validate_crc=True)
                # indexes, statistics, data end, attachments: not needed here
            except (McapError, struct.error, UnicodeDecodeError, ValueError):
                return


def _scan_messages(
    path: Path, topics: set[str] | None, scan: _Scan
) -> Iterator[tuple[Channel, Message]]:
    for rec in _records(path, scan):
        if isinstance(rec, Header):
            _check_header(path, rec)
        elif isinstance(rec, Schema):
            scan.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            _check_channel(path, rec, scan.schemas)
            scan.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            scan.metadata.append(rec)
        elif isinstance(rec, Message):
            if scan.header is None:
                _check_header(path, None)
            channel = scan.channels.get(rec.channel_id)
            if channel is None:
                raise BagError(f"{path}: message on unknown channel {rec.channel_id}")
            if topics is None or channel.topic in topics:
                yield channel, rec
    if scan.header is None:
        _check_header(path, None)


def _has_summary(path: Path) -> bool:
    """Whether the file ends with a footer and the closing magic (a finished file)."""
    size = path.stat().st_size
    footer_len = 9 + 8 + 8 + 4
    if size < 2 * len(MAGIC) + footer_len:
        return False
    with path.open("rb") as f:
        f.seek(size - len(MAGIC) - footer_len)
        tail = f.read(footer_len + len(MAGIC))
    return tail[-len(MAGIC) :] == MAGIC and tail[0] == Opcode.FOOTER


# -- public API ------------------------------------------------------------------------------
def read_messages(
    path: str | os.PathLike[str],
    topics: Iterable[str] | None = None,
    *,
    decode: bool = True,
) -> Iterator[BagMessage]:
    """Yield the messages of a bag (all topics, or only ``topics``).

    A finished file is read in log-time order through its indexes; a truncated one in file
    order up to its last complete chunk.

    Args:
        path: The ``.mcap`` file.
        topics: Topic names to keep (None: all).
        decode: Deserialise into message objects (False: only ``cdr`` bytes are filled).

    Raises:
        BagError: missing file, not an MCAP file, not a ``ros2`` profile, unknown schema or
            message encoding, or a message that does not decode.
    """
    p = _open_checked(path)
    wanted = None if topics is None else set(topics)
    if _has_summary(p):
        try:
            yield from _read_indexed(p, wanted, decode)
            return
        except BagError:
            raise
        except (McapError, struct.error, OSError, EOFError) as exc:
            raise BagError(f"{p}: corrupt MCAP file: {exc}") from None
    scan = _Scan()
    for channel, rec in _scan_messages(p, wanted, scan):
        yield _make(p, scan.schemas[channel.schema_id], channel, rec, decode)


def _make(p: Path, schema: Schema, channel: Channel, rec: Message, decode: bool) -> BagMessage:
    type_name = schema.name
    msg = _deserialize(p, channel.topic, type_name, rec.data, rec.log_time) if decode else None
    return BagMessage(channel.topic, type_name, msg, rec.log_time, rec.publish_time, rec.data)


def _read_indexed(p: Path, wanted: set[str] | None, decode: bool) -> Iterator[BagMessage]:
    with p.open("rb") as f:
        reader = make_reader(f)
        _check_header(p, reader.get_header())
        summary = reader.get_summary()
        if summary is None:
            raise BagError(f"{p}: the footer points to no summary")
        for channel in summary.channels.values():
            _check_channel(p, channel, summary.schemas)
        for schema, channel, rec in reader.iter_messages(topics=wanted):
            if schema is None:
                raise BagError(f"{p}: channel {channel.topic} has no schema")
            yield _make(p, schema, channel, rec, decode)


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Topics, types, counts, start/end time and duration of a bag (like ``ros2 bag info``).

    Uses the summary's statistics when the file is complete; otherwise scans the data.

    Raises:
        BagError: as :func:`read_messages`.
    """
    p = _open_checked(path)
    size = p.stat().st_size
    if _has_summary(p):
        try:
            with p.open("rb") as f:
                reader = make_reader(f)
                header = reader.get_header()
                _check_header(p, header)
                summary = reader.get_summary()
        except BagError:
            raise
        except (McapError, struct.error, OSError, EOFError) as exc:
            raise BagError(f"{p}: corrupt MCAP file: {exc}") from None
        if summary is not None and summary.statistics is not None:
            stats = summary.statistics
            topics = []
            for cid, ch in summary.channels.items():
                _check_channel(p, ch, summary.schemas)
                count = stats.channel_message_counts.get(cid, 0)
                topics.append(_topic_summary(ch, summary.schemas[ch.schema_id], count))
            return BagInfo(
                path=p,
                topics=tuple(topics),
                message_count=stats.message_count,
                start_ns=stats.message_start_time,
                end_ns=stats.message_end_time,
                complete=True,
                library=header.library,
                size_bytes=size,
            )
    scan = _Scan()
    counts: dict[int, int] = {}
    start, end, n = 0, 0, 0
    for channel, rec in _scan_messages(p, None, scan):
        counts[channel.id] = counts.get(channel.id, 0) + 1
        start = rec.log_time if n == 0 else min(start, rec.log_time)
        end = max(end, rec.log_time)
        n += 1
    topics = [
        _topic_summary(ch, scan.schemas[ch.schema_id], counts.get(cid, 0))
        for cid, ch in scan.channels.items()
    ]
    return BagInfo(
        path=p,
        topics=tuple(topics),
        message_count=n,
        start_ns=start,
        end_ns=end,
        complete=scan.complete,
        library=scan.header.library if scan.header else "",
        size_bytes=size,
    )


def _topic_summary(ch: Channel, schema: Schema, count: int) -> TopicSummary:
    return TopicSummary(
        name=ch.topic,
        type_name=schema.name,
        message_count=count,
        serialization_format=ch.message_encoding,
        offered_qos_profiles=ch.metadata.get("offered_qos_profiles", ""),
        type_hash=ch.metadata.get("topic_type_hash", ""),
    )
