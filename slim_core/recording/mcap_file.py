"""A small MCAP writer whose per-message cost is a struct pack and two appends.

The ``mcap`` package's writer builds a record object and several small writes per message:
3.75 us a message measured on a quiet machine (6.6 us on a loaded 2-core one), where this
writer takes about 1 us (and ``add_messages`` writes a whole batch at once); with eight
topics that is 30 us against 8 us of a 1.5 ms world step. It appends message records to a
bytearray, keeps the message index as lists, and writes a zstd-compressed chunk plus its
message indexes on ``flush_chunk``. Schema
and channel records go straight into the data section when registered, so every written chunk
is readable after a crash. The summary section (schemas, channels, statistics, chunk indexes,
summary offsets) uses the ``mcap`` package's record classes. Spec: https://mcap.dev/spec.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from typing import BinaryIO

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics, SummaryOffset

MAGIC = b"\x89MCAP0\r\n"
_MESSAGE = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_FIXED = 2 + 4 + 8 + 8


class McapFileWriter:
    """Writes one MCAP file (profile ros2) to ``stream``."""

    def __init__(self, stream: BinaryIO, library: str) -> None:
        self.stream = stream
        self._compressor = zstandard.ZstdCompressor(level=1)  # fast; recording must stay cheap
        self.schemas: list[Schema] = []
        self.channels: list[Channel] = []
        self.chunk_indexes: list[ChunkIndex] = []
        self.channel_counts: dict[int, int] = defaultdict(int)
        self.message_count = 0
        self.start_time = 2**64 - 1
        self.end_time = 0
        self.chunk = bytearray()  # message records of the open chunk
        self._index: dict[int, list[tuple[int, int]]] = defaultdict(list)
        self._chunk_start = 2**64 - 1
        self._chunk_end = 0
        stream.write(MAGIC)
        self._write_records(Header(profile="ros2", library=library))

    def _write_records(self, *records) -> None:
        builder = RecordBuilder()
        for record in records:
            record.write(builder)
        self.stream.write(builder.end())

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self.schemas) + 1, name=name, encoding=encoding, data=data)
        self.schemas.append(schema)
        self._write_records(schema)
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self.channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=metadata)
        self.channels.append(channel)
        self._write_records(channel)
        return channel.id

    def add_message(self, channel_id: int, sequence: int, log_time: int, data: bytes) -> None:
        chunk = self.chunk
        self._index[channel_id].append((log_time, len(chunk)))
        chunk += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, log_time)
        chunk += data
        if log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time

    def add_messages(self, channel_id: int, first_sequence: int, log_times: np.ndarray, payloads: np.ndarray) -> None:
        """Many messages of one channel at once: ``payloads`` (T, size) uint8, ``log_times`` (T,)."""
        n, size = payloads.shape
        if n == 0:
            return
        records = np.zeros(n, dtype=np.dtype({
            "names": ["opcode", "length", "channel", "sequence", "log_time", "publish_time", "data"],
            "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8", (np.uint8, (size,))],
            "offsets": [0, 1, 9, 11, 15, 23, 31], "itemsize": 31 + size,
        }))
        log_times = np.asarray(log_times, dtype=np.uint64)
        records["opcode"], records["length"], records["channel"] = Opcode.MESSAGE, _MESSAGE_FIXED + size, channel_id
        records["sequence"] = np.arange(first_sequence, first_sequence + n)
        records["log_time"] = records["publish_time"] = log_times
        records["data"] = payloads
        offsets = len(self.chunk) + np.arange(n) * (31 + size)
        self._index[channel_id].extend(zip(log_times.tolist(), offsets.tolist()))
        self.chunk += records.tobytes()
        self._chunk_start = min(self._chunk_start, int(log_times.min()))
        self._chunk_end = max(self._chunk_end, int(log_times.max()))

    def time_range(self) -> tuple[int, int]:
        """(first, last) log time of all messages added so far; (0, 0) before any."""
        first, last = min(self.start_time, self._chunk_start), max(self.end_time, self._chunk_end)
        return (first, last) if last >= first else (0, 0)

    def flush_chunk(self) -> None:
        """Write the open chunk and its message indexes, and hand them to the OS."""
        if not self.chunk:
            return
        raw = bytes(self.chunk)
        compressed = self._compressor.compress(raw)
        chunk_offset = self.stream.tell()
        body = b"".join((
            struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(raw), zlib.crc32(raw)),
            struct.pack("<I", 4), b"zstd",
            struct.pack("<Q", len(compressed)), compressed,
        ))
        self.stream.write(struct.pack("<BQ", Opcode.CHUNK, len(body)) + body)
        chunk_length = 9 + len(body)

        index_offsets, index_bytes = {}, []
        position = chunk_offset + chunk_length
        for channel_id, entries in self._index.items():
            pairs = np.asarray(entries, dtype="<u8").tobytes()
            record = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs), channel_id, len(pairs)) + pairs
            index_offsets[channel_id] = position
            position += len(record)
            index_bytes.append(record)
        self.stream.write(b"".join(index_bytes))
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length,
            message_index_offsets=index_offsets, message_index_length=position - chunk_offset - chunk_length,
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(raw),
        ))
        for channel_id, entries in self._index.items():
            self.channel_counts[channel_id] += len(entries)
            self.message_count += len(entries)
        self.start_time = min(self.start_time, self._chunk_start)
        self.end_time = max(self.end_time, self._chunk_end)
        self.chunk = bytearray()  # message records of the open chunk
        self._index = defaultdict(list)
        self._chunk_start, self._chunk_end = 2**64 - 1, 0
        self.stream.flush()

    def finish(self) -> None:
        """Last chunk, data end, summary and footer: the file is complete and indexed."""
        self.flush_chunk()
        self._write_records(DataEnd(data_section_crc=0))
        summary_start = self.stream.tell()
        builder, offsets = RecordBuilder(), []
        groups = (
            (Opcode.SCHEMA, self.schemas),
            (Opcode.CHANNEL, self.channels),
            (Opcode.STATISTICS, [Statistics(
                message_count=self.message_count, schema_count=len(self.schemas), channel_count=len(self.channels),
                attachment_count=0, metadata_count=0, chunk_count=len(self.chunk_indexes),
                message_start_time=self.start_time if self.message_count else 0, message_end_time=self.end_time,
                channel_message_counts=dict(self.channel_counts),
            )]),
            (Opcode.CHUNK_INDEX, self.chunk_indexes),
        )
        for opcode, records in groups:
            start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start, group_length=builder.count - start))
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), zlib.crc32(summary))
        self.stream.write(summary)
        self._write_records(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc))
        self.stream.write(MAGIC)
        self.stream.flush()
