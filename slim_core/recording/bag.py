"""rosbag2-compatible bags: a folder with ``metadata.yaml`` and one cdr-encoded ``.mcap`` file.

``BagWriter`` is the one recorder of slim: plain-Python code hands it message dicts
(``write``) or batches of encoded rows (``write_batch``, the world recorder), the ROS recorder
node the raw CDR bytes rclpy received (``write_raw``). Messages are grouped in zstd-compressed
MCAP chunks; a chunk is closed and handed to the OS at the first write after
``flush_period_s`` has passed since the last one (a ROS node also calls ``flush`` from a
timer), so killing the recording process, even with SIGKILL, loses at most that much data. A bag whose process died has no MCAP summary
or footer; ``BagReader(..., allow_truncated=True)`` reads its complete chunks.

``BagReader`` reads a bag folder or a bare ``.mcap`` file, checks every schema it holds against
``msgs_schemas/`` and decodes messages with rosbags' Jazzy type store. Problems raise
``BagError`` with one line that names the file.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from slim_core.recording import cdr
from slim_core.recording.mcap_file import MAGIC, McapFileWriter
from slim_core.recording.schemas import SchemaError, check_schema, schema_text
from slim_core.recording.topics import MSGTYPES, TOPICS, Qos, topic

ROSBAG2_VERSION = 9
# Limits on what a bag may make the reader allocate: slim writes 1 MiB chunks; a chunk that
# claims more than MAX_CHUNK_BYTES decompressed, or a bag beyond MAX_BAG_BYTES, is refused
# before it is inflated (a 98 KB file could otherwise claim gigabytes).
MAX_CHUNK_BYTES = 64 << 20
MAX_BAG_BYTES = 4 << 30
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml: 20x faster on metadata.yaml
_INFINITE = (9223372036, 854775807)  # rosbag2's "unspecified" duration (sec, nsec)


class BagError(ValueError):
    """A bag that cannot be read as slim expects; the message is one line naming the file."""


@cache
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@cache
def type_hash(msgtype: str) -> str:
    """RIHS01 type description hash, as rosbag2 Jazzy stores it."""
    return _typestore().hash_rihs01(msgtype)


def _yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_DUMPER, sort_keys=False)


@cache
def _qos_yaml(qos: Qos) -> str:
    """The offered_qos_profiles string rosbag2 stores in each MCAP channel's metadata."""
    return _yaml(qos_profiles(qos))


def qos_profiles(qos: Qos) -> list[dict[str, Any]]:
    """rosbag2 (metadata version 9) description of the offered QoS."""
    return [
        {
            "history": "keep_last",
            "depth": qos.depth,
            "reliability": qos.reliability,
            "durability": qos.durability,
            "deadline": dict(zip(("sec", "nsec"), _INFINITE)),
            "lifespan": dict(zip(("sec", "nsec"), _INFINITE)),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(zip(("sec", "nsec"), _INFINITE)),
            "avoid_ros_namespace_conventions": False,
        }
    ]


@dataclass
class _Channel:
    id: int
    msgtype: str
    qos: Qos
    count: int = 0


class BagWriter:
    """Writes one bag folder. Use as a context manager, or call ``close()``.

    Args:
        path: the bag folder to create (must not exist or be empty).
        flush_period_s: at most this much wall-clock time of data sits in memory.
        chunk_size: a chunk is also closed when it exceeds this many bytes.
        custom_data: extra strings for metadata.yaml's ``custom_data`` (e.g. the policy of the run).
    """

    def __init__(self, path: str | Path, *, flush_period_s: float = 0.5, chunk_size: int = 1 << 20,
                 custom_data: Mapping[str, str] | None = None) -> None:
        self.path = Path(path)
        self.custom_data = dict(custom_data or {})
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise ValueError(f"{self.path}: already exists; choose a new bag folder")
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self.flush_period_s = flush_period_s
        self.chunk_size = chunk_size
        self._stream = self.mcap_path.open("wb")
        self._writer = McapFileWriter(self._stream, library="slim")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._last_flush = time.monotonic()
        self._buffers: list[Callable[[], None]] = []
        self.closed = False
        self._write_metadata()  # an interrupted bag still has a (message-less) metadata.yaml

    def add_topic(self, name: str, msgtype: str | None = None, qos: Qos | None = None) -> None:
        """Register a topic; ``write``/``write_raw`` do it on first use of a table topic.

        Type and QoS default to the topic table's; other topics (the ROS graph's own) need
        ``msgtype``, which must be one of the types in ``msgs_schemas/``.
        """
        if name in self._channels:
            if msgtype is not None and msgtype != self._channels[name].msgtype:
                raise ValueError(f"{name} is recorded as {self._channels[name].msgtype}, not {msgtype}")
            return
        entry = TOPICS.get(name)
        if msgtype is None:
            msgtype = topic(name).msgtype
        qos = qos or (entry.qos if entry is not None else Qos())
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.add_schema(msgtype, "ros2msg", schema_text(msgtype).encode())
        metadata = {
            "offered_qos_profiles": _qos_yaml(qos),
            "topic_type_hash": type_hash(msgtype),
        }
        channel_id = self._writer.add_channel(name, "cdr", self._schemas[msgtype], metadata)
        self._channels[name] = _Channel(channel_id, msgtype, qos)

    def write(self, name: str, message: Mapping[str, Any], stamp_ns: int) -> None:
        """Encode a message dict (``slim_core.recording.messages``) and write it at ``stamp_ns``."""
        channel = self._channels.get(name)
        if channel is None:
            self.add_topic(name)
            channel = self._channels[name]
        self._add(channel, cdr.encode(channel.msgtype, message), stamp_ns)

    def write_raw(self, name: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        """Write already-serialized CDR bytes (e.g. from an rclpy raw subscription)."""
        channel = self._channels.get(name)
        if channel is None or channel.msgtype != msgtype:
            self.add_topic(name, msgtype)  # raises on a type change
            channel = self._channels[name]
        self._add(channel, bytes(data), stamp_ns)

    def write_batch(self, name: str, msgtype: str, stamps_ns: np.ndarray, payloads: np.ndarray) -> None:
        """Write T already-encoded messages of one topic: ``payloads`` (T, size) uint8 rows of CDR
        (``slim_core.recording.cdr.batch_*``), ``stamps_ns`` (T,)."""
        if self.closed:
            raise ValueError(f"{self.path}: bag is closed")
        self.add_topic(name, msgtype)
        channel = self._channels[name]
        self._writer.add_messages(channel.id, channel.count, stamps_ns, payloads)
        channel.count += len(payloads)

    def add_buffer(self, drain: Callable[[], None]) -> None:
        """Register a producer that buffers messages (``WorldRecorder``): ``flush`` and ``close``
        call ``drain`` first, so what it holds is written too."""
        self._buffers.append(drain)

    def _add(self, channel: _Channel, data: bytes, stamp_ns: int) -> None:
        if self.closed:
            raise ValueError(f"{self.path}: bag is closed")
        writer = self._writer
        writer.add_message(channel.id, channel.count, int(stamp_ns), data)
        channel.count += 1
        if time.monotonic() - self._last_flush >= self.flush_period_s or len(writer.chunk) > self.chunk_size:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS (call from a timer when messages are rare)."""
        for drain in self._buffers:
            drain()
        self._writer.flush_chunk()
        self._last_flush = time.monotonic()

    @property
    def message_count(self) -> int:
        return sum(c.count for c in self._channels.values())

    def close(self) -> None:
        if self.closed:
            return
        for drain in self._buffers:
            drain()
        self._writer.finish()
        self._stream.close()
        self.closed = True
        self._write_metadata()

    def _write_metadata(self) -> None:
        start, end = self._writer.time_range()
        duration = max(0, end - start)
        count = self.message_count
        info = {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": name,
                        "type": channel.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": qos_profiles(channel.qos),
                        "type_description_hash": type_hash(channel.msgtype),
                    },
                    "message_count": channel.count,
                }
                for name, channel in self._channels.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_path.name],
            "files": [
                {
                    "path": self.mcap_path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": {**self.custom_data, "writer": "slim", "complete": str(self.closed).lower()},
            "ros_distro": "jazzy",
        }
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(_yaml({"rosbag2_bagfile_information": info}))
        tmp.replace(self.path / "metadata.yaml")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class BagMessage:
    topic: str
    stamp_ns: int
    msgtype: str
    data: bytes

    def decode(self) -> Any:
        """The message as a rosbags dataclass (ROS attribute names); BagError for bytes that are not one."""
        try:
            return _typestore().deserialize_cdr(self.data, self.msgtype)
        except Exception as error:  # rosbags raises struct, index, unicode and its own errors
            raise BagError(f"a message on {self.topic} at {self.stamp_ns} ns is not valid {self.msgtype} CDR "
                           f"({type(error).__name__})") from None


class BagReader:
    """All messages of one bag, in recorded order.

    Args:
        path: a bag folder (``metadata.yaml`` + ``.mcap``) or an ``.mcap`` file.
        allow_truncated: read the complete chunks of a bag whose recording was interrupted,
            instead of refusing it. ``truncated`` then says whether the end was missing.
    """

    def __init__(self, path: str | Path, *, allow_truncated: bool = False) -> None:
        self.path = Path(path)
        self.mcap_path = self._find_mcap(self.path)
        self.truncated = False
        self.custom_data = self._custom_data(self.path)
        self.topics: dict[str, str] = {}  # topic -> msgtype
        self._messages: list[BagMessage] = []
        self._read(allow_truncated)
        self._sort()

    @staticmethod
    def _find_mcap(path: Path) -> Path:
        if path.is_file():
            return path
        if not path.is_dir():
            raise BagError(f"{path}: no such bag folder or .mcap file")
        metadata = path / "metadata.yaml"
        if metadata.is_file():
            files = BagReader._metadata(path)["relative_file_paths"]
            if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
                raise BagError(f"{metadata}: relative_file_paths must be a list of file names, got {files!r:.80}")
            if len(files) != 1:
                raise BagError(f"{metadata}: slim reads single-file bags, this one lists {len(files)} files")
            candidate = path / files[0]
            if not candidate.is_file():
                raise BagError(f"{metadata}: lists {files[0]}, which is missing")
            return candidate
        found = sorted(path.glob("*.mcap"))
        if len(found) != 1:
            raise BagError(f"{path}: expected one .mcap file in the bag folder, found {len(found)}")
        return found[0]

    @staticmethod
    def _metadata(path: Path) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping of ``path``/metadata.yaml; BagError unless it is one."""
        metadata = path / "metadata.yaml"
        try:
            info = yaml.safe_load(metadata.read_text())["rosbag2_bagfile_information"]
            if not isinstance(info, dict):
                raise TypeError("rosbag2_bagfile_information is not a mapping")
            info["relative_file_paths"]
        except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as error:
            raise BagError(f"{metadata}: not a rosbag2 metadata file ({type(error).__name__}: {error})".splitlines()[0]) from None
        return info

    @staticmethod
    def _custom_data(path: Path) -> dict[str, str]:
        """metadata.yaml's ``custom_data`` (read after ``_find_mcap`` has checked the file), or {}."""
        if not (path / "metadata.yaml").is_file():
            return {}
        custom = BagReader._metadata(path).get("custom_data") or {}
        if not isinstance(custom, dict):
            raise BagError(f"{path / 'metadata.yaml'}: custom_data must be a mapping of strings, got {type(custom).__name__}")
        return {str(k): str(v) for k, v in custom.items()}

    def _read(self, allow_truncated: bool) -> None:
        schemas: dict[int, Schema] = {}
        channels: dict[int, tuple[str, str]] = {}
        where = self.mcap_path
        size = where.stat().st_size
        with where.open("rb") as stream:
            if stream.read(8) != MAGIC:
                raise BagError(f"{where}: not an MCAP file (it does not start with the MCAP magic bytes)")
            stream.seek(0)
            try:
                reader = StreamReader(stream, emit_chunks=True, validate_crcs=True, record_size_limit=MAX_CHUNK_BYTES)
                inflated = 0
                for outer in reader.records:
                    if isinstance(outer, Chunk):
                        inflated += self._check_chunk(outer, inflated)
                        records = breakup_chunk(outer, validate_crc=True)
                    else:
                        records = [outer]
                    for record in records:
                        if isinstance(record, Schema):
                            schemas[record.id] = record
                        elif isinstance(record, Channel):
                            channels[record.id] = self._channel(record, schemas)
                        elif isinstance(record, Message):
                            if record.channel_id not in channels:
                                raise BagError(f"{where}: a message on channel {record.channel_id}, which no channel record defines")
                            name, msgtype = channels[record.channel_id]
                            self._messages.append(BagMessage(name, record.log_time, msgtype, record.data))
            except BagError:
                raise
            except Exception as error:  # mcap, zstd and struct each raise their own types
                # A record cut off by the end of the file is truncation (an interrupted
                # recording); anything failing before the end is corruption.
                if not (isinstance(error, EndOfFile) or stream.tell() >= size):
                    raise BagError(f"{where}: corrupt MCAP ({type(error).__name__}: {error})".splitlines()[0]) from None
                if not allow_truncated:
                    raise BagError(
                        f"{where}: truncated after {len(self._messages)} messages (recording interrupted?); "
                        f"`slim bag repair {self.path}` rewrites it whole, or pass --allow-truncated to read its complete chunks"
                    ) from None
                self.truncated = True

    def _check_chunk(self, chunk: Chunk, inflated: int) -> int:
        """The decompressed size of ``chunk`` once it is known to be within the limits."""
        if chunk.compression not in ("", "zstd"):
            raise BagError(f"{self.mcap_path}: chunk compression {chunk.compression!r} is not supported (slim writes zstd)")
        if chunk.uncompressed_size > MAX_CHUNK_BYTES:
            raise BagError(f"{self.mcap_path}: a chunk claims {chunk.uncompressed_size} bytes decompressed "
                           f"(limit {MAX_CHUNK_BYTES >> 20} MiB): corrupt or hostile file")
        if inflated + chunk.uncompressed_size > MAX_BAG_BYTES:
            raise BagError(f"{self.mcap_path}: more than {MAX_BAG_BYTES >> 30} GiB of messages decompressed: "
                           "too large to read at once")
        return chunk.uncompressed_size

    def _sort(self) -> None:
        # Batched writers group a chunk's messages by topic; stable order by time restores the
        # recorded sequence (messages of one stamp keep their file order).
        self._messages.sort(key=lambda m: m.stamp_ns)

    def _channel(self, record: Channel, schemas: dict[int, Schema]) -> tuple[str, str]:
        schema = schemas.get(record.schema_id)
        if schema is None or record.message_encoding != "cdr":
            raise BagError(f"{self.mcap_path}: topic {record.topic} is not cdr with a ros2msg schema")
        if record.topic in TOPICS and schema.name != TOPICS[record.topic].msgtype:
            raise BagError(f"{self.mcap_path}: topic {record.topic} has type {schema.name}, slim expects {TOPICS[record.topic].msgtype}")
        if schema.name in MSGTYPES:
            try:
                check_schema(schema.data.decode(), schema.name)
            except (SchemaError, UnicodeDecodeError) as error:
                raise BagError(f"{self.mcap_path}: topic {record.topic}: {error}") from None
        self.topics[record.topic] = schema.name
        return record.topic, schema.name

    def __len__(self) -> int:
        return len(self._messages)

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        wanted = None if topics is None else set(topics)
        return (m for m in self._messages if wanted is None or m.topic in wanted)

    def counts(self) -> dict[str, int]:
        counts: dict[str, int] = defaultdict(int)
        for message in self._messages:
            counts[message.topic] += 1
        return dict(counts)

    def require(self, topics: Iterable[str]) -> None:
        """BagError naming the first of ``topics`` without messages or of another type than the table's."""
        counts = self.counts()
        for name in topics:
            expected = topic(name).msgtype
            if name in self.topics and self.topics[name] != expected:
                raise BagError(f"{self.mcap_path}: topic {name} has type {self.topics[name]}, slim expects {expected}")
            if not counts.get(name):
                present = ", ".join(sorted(counts)) or "none"
                raise BagError(f"{self.mcap_path}: no messages on {name} (topics present: {present})")

    def decoded(self, name: str) -> list[tuple[int, Any]]:
        """(stamp_ns, decoded message) of every message on ``name``."""
        return [(m.stamp_ns, m.decode()) for m in self.messages([name])]


def repair_bag(path: str | Path) -> tuple[Path, int]:
    """Rewrite an interrupted bag so that every reader opens it (like ``ros2 bag reindex``).

    The complete chunks of the bag folder ``path`` are written again, with the MCAP summary,
    footer and a metadata.yaml counting them; the cut file is kept beside it as
    ``<name>.truncated``. Returns (the new .mcap, messages kept); BagError if the bag is complete.
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path}: slim bag repair takes a bag folder (metadata.yaml + .mcap)")
    reader = BagReader(path, allow_truncated=True)
    if not reader.truncated:
        raise BagError(f"{reader.mcap_path}: complete (summary and footer present): nothing to repair")
    custom = {k: v for k, v in reader.custom_data.items() if k not in ("writer", "complete")}
    scratch = path.parent / f".{path.name}.repair"
    if scratch.exists():
        raise BagError(f"{scratch}: left from an earlier repair; remove it first")
    try:
        with BagWriter(scratch / path.name, custom_data={**custom, "repaired_from": reader.mcap_path.name}) as writer:
            for name, msgtype in reader.topics.items():
                writer.add_topic(name, msgtype)
            for message in reader.messages():
                writer.write_raw(message.topic, message.msgtype, message.data, message.stamp_ns)
        kept = reader.mcap_path.with_name(reader.mcap_path.name + ".truncated")
        reader.mcap_path.replace(kept)
        repaired = path / writer.mcap_path.name
        writer.mcap_path.replace(repaired)
        (scratch / path.name / "metadata.yaml").replace(path / "metadata.yaml")
    finally:
        for leftover in sorted(scratch.rglob("*"), reverse=True):
            leftover.rmdir() if leftover.is_dir() else leftover.unlink()
        if scratch.exists():
            scratch.rmdir()
    return repaired, len(reader)
