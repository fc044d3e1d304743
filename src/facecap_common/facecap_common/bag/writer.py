"""Writing rosbag2-compatible MCAP files from rclpy messages or serialised CDR bytes."""
from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from enum import Enum
from typing import IO, Iterable

from mcap import __version__ as mcap_version
from mcap.exceptions import McapError
from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile
from rclpy.serialization import serialize_message

from ..errors import BagError
from .qos import DEFAULT_QOS, qos_to_yaml
from .schema import message_definition, normalize_type_name, type_hash, type_name_of

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
LIBRARY = f"facecap (mcap-python {mcap_version})"


class BagFullError(BagError):
    """Less free space than the writer's ``reserve_bytes`` is left: nothing more is written; the
    bag can still be closed (its summary fits in the reserve)."""


class Compression(Enum):
    """Chunk compression. ZSTD gives the smallest files; LZ4 is cheaper for live 1080p recording."""
    NONE = "none"
    LZ4 = "lz4"
    ZSTD = "zstd"

    @classmethod
    def parse(cls, value: "Compression | str") -> "Compression":
        if isinstance(value, cls):
            return value
        try:
            return cls(str(value).lower())
        except ValueError:
            raise BagError(f"unknown compression '{value}' (use one of "
                           f"{', '.join(c.value for c in cls)})") from None


def _check_compression(c: Compression) -> CompressionType:
    if c is Compression.ZSTD:
        try:
            import zstandard  # noqa: F401
        except ImportError:
            raise BagError("zstd compression needs the 'zstandard' package "
                           "(pip install zstandard, or use compression 'lz4'/'none')") from None
        return CompressionType.ZSTD
    if c is Compression.LZ4:
        try:
            import lz4.frame  # noqa: F401
        except ImportError:
            raise BagError("lz4 compression needs the 'lz4' package "
                           "(pip install lz4, or use compression 'zstd'/'none')") from None
        return CompressionType.LZ4
    return CompressionType.NONE


class _FileSink:
    """An unbuffered output file whose ``write`` writes everything or raises.

    The mcap Writer buffers a chunk in memory and writes it in one call, so a Python buffer
    adds nothing but data that a failed write leaves behind (and that closing would try to write
    again); a plain unbuffered file may write short without an error at a size limit.
    """

    def __init__(self, path: str):
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0)
        self._fd = os.open(path, flags, 0o644)
        self.name = path

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        while view:
            view = view[os.write(self._fd, view):]
        return len(data)

    def tell(self) -> int:
        return os.lseek(self._fd, 0, os.SEEK_CUR)

    def fileno(self) -> int:
        return self._fd

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)


@dataclass
class _Channel:
    id: int
    type_name: str
    sequence: int = 0


@dataclass
class BagWriter:
    """Writes one ``.mcap`` file (or a binary stream) in rosbag2's MCAP layout.

    Use as a context manager; the file is complete (summary, Statistics, footer) once closed,
    also when the ``with`` body raised. Each topic gets its schema and channel on first use.

    Crash safety (the recorder): :meth:`flush` ends the chunk in progress and hands everything
    to the OS, so a killed process loses only what came after the last flush, and the complete
    chunks can be recovered (:mod:`facecap_common.bag.recover`). With ``reserve_bytes`` a message
    that would leave less free space than that on the file system raises :class:`BagFullError`
    before anything is written (the bag stays closable: its summary fits in the reserve). Any
    other write error (ENOSPC, EFBIG, EIO) truncates the file back to the last flush, so that it
    ends with complete chunks, and raises :class:`BagError` saying how to recover it.
    """
    output: str | os.PathLike | IO[bytes]
    compression: Compression | str = Compression.ZSTD
    chunk_size: int = 4 * 1024 * 1024
    _writer: Writer = field(init=False, repr=False)
    _stream: IO[bytes] = field(init=False, repr=False)
    _owns_stream: bool = field(init=False, default=False, repr=False)
    _schemas: dict = field(init=False, default_factory=dict, repr=False)
    _channels: dict = field(init=False, default_factory=dict, repr=False)
    _closed: bool = field(init=False, default=False, repr=False)
    reserve_bytes: int = 0
    message_count: int = field(init=False, default=0)
    _flushed_offset: int = field(init=False, default=0, repr=False)
    _unflushed_bytes: int = field(init=False, default=0, repr=False)
    _broken: str | None = field(init=False, default=None, repr=False)

    def __post_init__(self):
        self.compression = Compression.parse(self.compression)
        ctype = _check_compression(self.compression)
        if isinstance(self.output, (str, os.PathLike)):
            self.name = os.fspath(self.output)
            try:
                self._stream = _FileSink(self.name)
            except OSError as e:
                raise BagError(f"cannot write bag '{self.name}': {e.strerror}") from None
            self._owns_stream = True
        else:
            self.name = getattr(self.output, "name", "<stream>")
            self._stream = self.output
        self._writer = Writer(self._stream, chunk_size=self.chunk_size, compression=ctype)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        if self._owns_stream:
            self._guarded(self._stream.flush)
            self._flushed_offset = self._stream.tell()

    # --- writing -------------------------------------------------------------------------------
    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int | None = None,
              qos: QoSProfile | Iterable[QoSProfile] | None = None) -> None:
        """Record an rclpy message. ``qos``: the profile(s) the topic's publisher(s) offered
        (default: reliable, keep last 10, volatile); only the first call for a topic uses it."""
        type_name = type_name_of(msg)
        data = serialize_message(msg)
        self.write_serialized(topic, type_name, data, log_time_ns, publish_time_ns, qos)

    def write_serialized(self, topic: str, type_name: str, data: bytes, log_time_ns: int,
                         publish_time_ns: int | None = None,
                         qos: QoSProfile | Iterable[QoSProfile] | None = None) -> None:
        """Record an already serialised (CDR) message of type ``type_name`` (``pkg/msg/Type``)."""
        if self._closed:
            raise BagError(f"bag '{self.name}' is closed")
        if self._broken:
            raise BagError(self._broken)
        self._check_free_space(len(data))
        channel = self._channel(topic, normalize_type_name(type_name), qos)
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        if log_time_ns < 0 or publish_time_ns < 0:
            raise BagError(f"bag '{self.name}': negative timestamp on topic '{topic}'")
        self._guarded(lambda: self._writer.add_message(
            channel.id, log_time=log_time_ns, data=bytes(data), publish_time=publish_time_ns,
            sequence=channel.sequence))
        channel.sequence += 1
        self.message_count += 1
        self._unflushed_bytes += len(data)
        if self._owns_stream and self._stream.tell() != self._flushed_offset:
            # the Writer ended a full chunk (messages of a chunk in progress stay in memory):
            # hand it to the OS now, so that it survives a kill or a later write error
            self._guarded(self._stream.flush)
            self._flushed_offset = self._stream.tell()
            self._unflushed_bytes = 0

    def flush(self) -> None:
        """End the chunk in progress and hand everything written so far to the OS (not fsync:
        a killed process loses nothing that was flushed; a power cut may)."""
        if self._closed or self._broken:
            return
        self._guarded(self._writer.flush)
        self._unflushed_bytes = 0
        if self._owns_stream:
            self._flushed_offset = self._stream.tell()

    def _check_free_space(self, size: int) -> None:
        if not self.reserve_bytes or not self._owns_stream:
            return
        try:
            st = os.fstatvfs(self._stream.fileno())
        except OSError:
            return
        free = st.f_bavail * st.f_frsize
        if free - self._unflushed_bytes - size < self.reserve_bytes:
            raise BagFullError(f"bag '{self.name}': less than {self.reserve_bytes / 2**20:.0f} MiB "
                               f"free on its file system; stopped writing")

    def _guarded(self, write) -> None:
        """Run a write of the mcap Writer; on an OS error cut the file back to the last flush."""
        try:
            write()
        except (OSError, McapError) as e:
            problem = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            kept = ""
            if self._owns_stream and isinstance(e, OSError):
                try:
                    os.ftruncate(self._stream.fileno(), self._flushed_offset)
                    kept = (f"; the file ends with the complete chunks written before (make it "
                            f"readable with: facecap bag recover {self.name} -o FIXED.mcap)")
                except OSError:
                    pass
            self._broken = f"cannot write bag '{self.name}' ({problem}){kept}"
            raise BagError(self._broken) from None

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record (free-form string key/values, e.g. the session file's name)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, data: bytes, media_type: str,
                       log_time_ns: int = 0) -> None:
        """An Attachment record: a whole file carried in the bag (e.g. ``session.yaml``,
        media type ``application/yaml``), read back by :meth:`BagReader.attachments`.
        ``log_time_ns`` is also the creation time (fixed, so equal content gives equal bags)."""
        if self._closed:
            raise BagError(f"bag '{self.name}' is closed")
        try:
            self._writer.add_attachment(create_time=int(log_time_ns), log_time=int(log_time_ns),
                                        name=str(name), media_type=str(media_type),
                                        data=bytes(data))
        except (OSError, McapError) as e:
            raise BagError(f"cannot write bag '{self.name}': {e}") from None

    def _channel(self, topic: str, type_name: str, qos) -> _Channel:
        channel = self._channels.get(topic)
        if channel is not None:
            if channel.type_name != type_name:
                raise BagError(f"bag '{self.name}': topic '{topic}' is recorded as "
                               f"{channel.type_name}, cannot add a {type_name} message")
            return channel
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=type_name, encoding=SCHEMA_ENCODING,
                data=message_definition(type_name).encode("utf-8"))
            self._schemas[type_name] = schema_id
        profiles = [DEFAULT_QOS] if qos is None else qos
        metadata = {"offered_qos_profiles": qos_to_yaml(profiles),
                    "topic_type_hash": type_hash(type_name)}
        channel_id = self._writer.register_channel(topic=topic, message_encoding=MESSAGE_ENCODING,
                                                   schema_id=schema_id, metadata=metadata)
        channel = self._channels[topic] = _Channel(channel_id, type_name)
        return channel

    # --- closing -------------------------------------------------------------------------------
    def close(self) -> None:
        """Write the summary (schemas, channels, Statistics, indexes) and the footer."""
        if self._closed:
            return
        self._closed = True
        if self._broken:
            self._abandon()
            return
        try:
            self._writer.finish()
            if self._owns_stream:
                self._stream.close()
            elif isinstance(self._stream, io.BufferedIOBase):
                self._stream.flush()
        except (OSError, McapError) as e:
            raise BagError(f"cannot finish bag '{self.name}': {e}") from None

    def _abandon(self) -> None:
        """Close the file after a write error without writing more (it was cut back to the last
        flush)."""
        if self._owns_stream:
            self._stream.close()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def topics(self) -> dict[str, str]:
        """Topics written so far -> ``pkg/msg/Type``."""
        return {t: c.type_name for t, c in self._channels.items()}
