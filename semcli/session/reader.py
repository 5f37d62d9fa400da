"""Open any recording (MCAP file, rosbag2 folder or .db3/.mcap file, ROS 1 bag) behind one small interface.

Messages come out raw (cheap header stamps without deserialising) and are decoded on demand into ROS 2
message objects of the typestore in :mod:`semcli.session.messages`, whatever the container. A bare MCAP
file is walked record by record, so one whose writer was killed is read up to its last complete chunk.
"""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from rosbags.interfaces import Connection
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.serde import SerdeError
from zstandard import ZstdError

from semcli.errors import InputError
from semcli.session import messages as m

MCAP_MAGIC = b"\x89MCAP0\r\n"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
CORRUPT_RECORD = (McapError, ValueError, struct.error, EOFError, ZstdError, RuntimeError)
"""What parsing a damaged MCAP record raises (lz4 raises RuntimeError on corrupt data, zstandard ZstdError)."""
STRAY_TAIL = 4
"""librealsense appends this many bytes to serialised images; a strict deserialiser rejects them."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording: its message type and how many messages it holds."""

    topic: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class RawMessage:
    """One undecoded message: payload in the container's serialisation (CDR or ROS 1)."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes | memoryview


@dataclass(frozen=True)
class Recovery:
    """What was read of a recording whose writer did not finish it (no footer, truncated tail)."""

    bytes_read: int
    bytes_total: int
    messages: int
    reason: str

    def note(self) -> str:
        """A one-line human summary, e.g. for `semcli info`."""
        pct = 100.0 * self.bytes_read / max(self.bytes_total, 1)
        return (
            f"recovered {self.messages} messages from the first {self.bytes_read} of {self.bytes_total} bytes "
            f"({pct:.1f}%): {self.reason}"
        )


class Recording(ABC):
    """Base of the container readers: topics, metadata, raw messages in file order, decoding."""

    format: str = ""
    ros1: bool = False

    def __init__(self, path: Path) -> None:
        self.path = path
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.recovery: Recovery | None = None
        self.start_ns = 0
        self.end_ns = 0
        self.trimmed_messages = 0
        """Decodes that only succeeded after dropping librealsense's stray trailing bytes."""

    @abstractmethod
    def messages(self, topics: Collection[str]) -> Iterator[RawMessage]:
        """The messages on ``topics``, in the order the file stores them."""

    def header_stamp_ns(self, raw: RawMessage) -> int:
        """The std_msgs/Header stamp of a stamped message, read from the bytes without deserialising."""
        data = bytes(raw.data[:12])
        if len(data) < 12:
            raise InputError(f"{self.path}: {raw.topic}: message too short for a std_msgs/Header ({len(data)} bytes)")
        if self.ros1:  # uint32 seq, uint32 secs, uint32 nsecs
            sec, nsec = struct.unpack_from("<II", data, 4)
        else:  # 4-byte CDR encapsulation, then int32 sec, uint32 nanosec
            sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
        return sec * 1_000_000_000 + nsec

    def decode(self, raw: RawMessage) -> Any:
        """Deserialise into a ROS 2 (Humble) message object; tolerates librealsense's stray trailing bytes."""
        store = m.typestore()
        if raw.msgtype not in store.fielddefs:
            raise InputError(f"{self.path}: {raw.topic}: unsupported message type {raw.msgtype}")
        try:
            return self._deserialize(raw.data, raw.msgtype)
        except SerdeError as exc:
            if "size mismatch" not in str(exc) or len(raw.data) <= STRAY_TAIL:
                raise InputError(f"{self.path}: {raw.topic}: cannot decode {raw.msgtype}: {exc}") from exc
        try:
            msg = self._deserialize(raw.data[:-STRAY_TAIL], raw.msgtype)
        except SerdeError as exc:
            raise InputError(f"{self.path}: {raw.topic}: cannot decode {raw.msgtype}: {exc}") from exc
        self.trimmed_messages += 1
        return msg

    def _deserialize(self, data: bytes | memoryview, msgtype: str) -> Any:
        store = m.typestore()
        if self.ros1:
            return store.deserialize_cdr(store.ros1_to_cdr(bytes(data), msgtype), msgtype)
        return store.deserialize_cdr(bytes(data), msgtype)

    @abstractmethod
    def close(self) -> None:
        """Release the file."""


class BagRecording(Recording):
    """A ROS 1 bag or a rosbag2 bag (folder, or a single .db3/.mcap file), through rosbags."""

    def __init__(self, path: Path, *, ros1: bool) -> None:
        super().__init__(path)
        self.ros1 = ros1
        self.format = "ros1 bag" if ros1 else "rosbag2"
        try:
            self._reader: Ros1Reader | Ros2Reader = Ros1Reader(path) if ros1 else Ros2Reader(path)
            self._reader.open()
        except Exception as exc:  # rosbags raises several unrelated types for unreadable files
            raise InputError(f"{path}: not a readable {self.format}: {exc}") from exc
        if not ros1:
            self.format = f"rosbag2 ({'sqlite3' if path.suffix == '.db3' else self._storage()})"
        counts: dict[str, int] = {}
        for c in self._reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
            self.topics[c.topic] = TopicInfo(c.topic, c.msgtype, counts[c.topic])
        if self._reader.message_count:
            self.start_ns, self.end_ns = self._reader.start_time, self._reader.end_time - 1

    def _storage(self) -> str:
        text = (self.path / "metadata.yaml").read_text(errors="replace")
        return "mcap" if "storage_identifier: mcap" in text else "sqlite3"

    def messages(self, topics: Collection[str]) -> Iterator[RawMessage]:
        conns: list[Connection] = [c for c in self._reader.connections if c.topic in topics]
        if not conns:
            return
        for conn, t, data in self._reader.messages(connections=conns):
            yield RawMessage(conn.topic, conn.msgtype, int(t), data)

    def close(self) -> None:
        self._reader.close()


class McapRecording(Recording):
    """A bare MCAP session file, walked record by record so a truncated tail ends the data cleanly."""

    format = "mcap"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self._size = path.stat().st_size
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        n = 0
        for raw in self._walk(None, collect=True):
            counts[raw.topic] = counts.get(raw.topic, 0) + 1
            types[raw.topic] = raw.msgtype
            self.start_ns = raw.log_time_ns if n == 0 else min(self.start_ns, raw.log_time_ns)
            self.end_ns = max(self.end_ns, raw.log_time_ns)
            n += 1
        if n == 0 and self.recovery is not None:
            raise InputError(f"{path}: truncated MCAP recording with no complete chunk ({self.recovery.reason})")
        if self.recovery is not None:
            self.recovery = Recovery(self.recovery.bytes_read, self._size, n, self.recovery.reason)
        self.topics = {t: TopicInfo(t, types[t], c) for t, c in counts.items()}

    def messages(self, topics: Collection[str]) -> Iterator[RawMessage]:
        yield from self._walk(set(topics), collect=False)

    def close(self) -> None:
        """Nothing to release: each walk opens and closes the file itself."""

    def _walk(self, wanted: set[str] | None, *, collect: bool) -> Iterator[RawMessage]:
        """Yield messages of complete records; on a truncated or corrupt tail stop and note it (``collect``)."""
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        with open(self.path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise InputError(f"{self.path}: not an MCAP file")
            pos = len(MCAP_MAGIC)
            data_end = False
            while True:
                head = f.read(9)
                body = b""
                if len(head) == 9:
                    opcode, length = struct.unpack("<BQ", head)
                    body = f.read(length) if pos + 9 + length <= self._size else b""
                if len(head) < 9 or len(body) < length:
                    reason = (
                        "all data present, the summary or footer was cut off"
                        if data_end
                        else f"the record at byte {pos} was cut off"
                    )
                    break
                try:
                    records = [] if data_end else _parse_record(opcode, body)
                except CORRUPT_RECORD as exc:
                    reason = f"corrupt record (opcode {opcode:#x}) at byte {pos}: {exc}"
                    break
                for rec in records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                    elif isinstance(rec, Message) and rec.channel_id in channels:
                        topic, msgtype = channels[rec.channel_id]
                        if wanted is None or topic in wanted:
                            yield RawMessage(topic, msgtype, rec.log_time, rec.data)
                    elif isinstance(rec, Metadata) and collect:
                        self.metadata[rec.name] = dict(rec.metadata)
                pos += 9 + length
                data_end = data_end or opcode == Opcode.DATA_END
                if opcode == Opcode.FOOTER:
                    if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
                        return
                    reason = "the closing magic was cut off"
                    break
        if collect:
            self.recovery = Recovery(pos, self._size, 0, reason)


def _parse_record(opcode: int, body: bytes) -> list[Any]:
    """The records in one top-level MCAP record body (a chunk expands to its messages, CRC-checked)."""
    stream = ReadDataStream(BytesIO(body))
    if opcode == Opcode.CHUNK:
        return list(breakup_chunk(Chunk.read(stream), validate_crc=True))
    if opcode == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    parsers = {
        Opcode.SCHEMA: Schema.read,
        Opcode.CHANNEL: Channel.read,
        Opcode.METADATA: Metadata.read,
    }
    parse = parsers.get(opcode)
    return [parse(stream)] if parse else []


def open_recording(path: str | Path) -> Recording:
    """Open a recording by content: MCAP file, ROS 1 bag, rosbag2 .db3 file or rosbag2 folder."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if p.is_dir():
        if not (p / "metadata.yaml").exists():
            raise InputError(f"{p}: not a recording (a folder without a rosbag2 metadata.yaml)")
        return BagRecording(p, ros1=False)
    with open(p, "rb") as f:
        head = f.read(16)
    if head.startswith(MCAP_MAGIC):
        return McapRecording(p)
    if head.startswith(ROS1_MAGIC):
        return BagRecording(p, ros1=True)
    if head.startswith(SQLITE_MAGIC) and p.suffix == ".db3":
        return BagRecording(p, ros1=False)
    if not head:
        raise InputError(f"{p}: empty file, not a recording")
    raise InputError(f"{p}: not a recording (expected MCAP, ROS 1 bag, rosbag2 .db3 or a rosbag2 folder)")
