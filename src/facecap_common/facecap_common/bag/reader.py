"""Reading ROS 2 MCAP bags back into rclpy messages (or raw CDR bytes, for replay)."""
from __future__ import annotations

import contextlib
import importlib
import io
import os
import struct
import zlib
from typing import IO, Iterable, Iterator, NamedTuple

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from ..errors import BagError
from .qos import qos_from_yaml
from .schema import normalize_type_name, split_type_name

MAGIC = b"\x89MCAP0\r\n"
_MIN_SIZE = 2 * len(MAGIC) + 9 + 20  # magics, header record, footer record

# Everything the mcap package and the decompressors raise on a damaged file.
_READ_ERRORS: tuple = (McapError, struct.error, EOFError, ValueError, KeyError, IndexError,
                       zlib.error, MemoryError, RuntimeError, UnicodeDecodeError)
try:
    import zstandard
    _READ_ERRORS += (zstandard.ZstdError,)
except ImportError:  # pragma: no cover - mcap depends on zstandard
    pass


class BagMessage(NamedTuple):
    topic: str
    msg: object
    log_time_ns: int
    publish_time_ns: int


class BagAttachment(NamedTuple):
    name: str
    media_type: str
    data: bytes
    log_time_ns: int


class RawBagMessage(NamedTuple):
    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


def message_class(type_name: str):
    """The rclpy class of ``pkg/msg/Type``; :class:`BagError` if it is not installed."""
    pkg, ns, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
        cls = getattr(module, name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {pkg}/{ns}/{name} is not installed "
                       f"(no Python module {pkg}.{ns}.{name})") from None
    return cls


def _first_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0]}" if text else type(e).__name__


class BagReader:
    """Random-access reader of one ``.mcap`` file (or seekable binary stream) written by
    :class:`BagWriter`, rosbag2 or any ROS 2 MCAP writer (profile ``ros2``, ``cdr`` messages).

    Opening checks the magic at both ends and reads the summary; a file that is not MCAP, is
    truncated (e.g. a recorder that was killed) or has a damaged summary raises :class:`BagError`.
    """

    def __init__(self, path: str | os.PathLike | IO[bytes]):
        if hasattr(path, "read") and hasattr(path, "seek"):
            self._stream: IO[bytes] | None = path
            self.path = getattr(path, "name", "<stream>")
        else:
            self._stream = None
            self.path = os.fspath(path)
        try:
            with self._open() as f:
                f.seek(0, io.SEEK_END)
                size = f.tell()
                f.seek(0)
                head = f.read(len(MAGIC))
                f.seek(max(0, size - len(MAGIC)))
                tail = f.read(len(MAGIC))
        except OSError as e:
            raise self._error(f"cannot open: {e.strerror or e}") from None
        if head != MAGIC:
            raise self._error("not an MCAP file (bad magic bytes at the start)")
        if size < _MIN_SIZE or tail != MAGIC:
            raise self._error(f"truncated: no MCAP footer at the end (the recording was not "
                              f"closed cleanly); recover its complete chunks with: "
                              f"facecap bag recover {self.path} -o FIXED.mcap")
        try:
            with self._open() as f:
                reader = SeekingReader(f, validate_crcs=True)
                self.profile = reader.get_header().profile
                summary = reader.get_summary()
                self._metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except OSError as e:
            raise self._error(f"cannot read: {e.strerror or e}") from None
        except _READ_ERRORS as e:
            raise self._error(f"damaged MCAP summary ({_first_line(e)})") from None
        if summary is None or summary.statistics is None:
            raise self._error(f"has no summary/Statistics record (the file may be truncated: "
                              f"facecap bag recover {self.path} -o FIXED.mcap)")
        self._summary = summary
        self._channels: dict[int, Channel] = dict(summary.channels)
        self._schemas: dict[int, Schema] = dict(summary.schemas)

    def _open(self):
        """A binary file object at offset 0: the caller's stream, or the file."""
        if self._stream is not None:
            self._stream.seek(0)
            return contextlib.nullcontext(self._stream)
        return open(self.path, "rb")

    def _error(self, problem: str) -> BagError:
        return BagError(f"bag '{self.path}': {problem}")

    # --- summary -------------------------------------------------------------------------------
    def _type_of(self, channel: Channel) -> str:
        schema = self._schemas.get(channel.schema_id)
        if schema is None:
            raise self._error(f"topic '{channel.topic}' has no schema")
        try:
            return normalize_type_name(schema.name)
        except BagError as e:
            raise self._error(f"topic '{channel.topic}': {e}") from None

    def topics(self) -> dict[str, str]:
        """Topic -> ``pkg/msg/Type``, in channel order."""
        out = {}
        for channel in self._channels.values():
            out.setdefault(channel.topic, self._type_of(channel))
        return out

    def qos_profiles(self, topic: str) -> list[QoSProfile]:
        """The QoS profiles the topic's publishers offered when recorded (may be empty)."""
        profiles: list[QoSProfile] = []
        for channel in self._channels.values():
            if channel.topic == topic:
                text = channel.metadata.get("offered_qos_profiles", "")
                try:
                    profiles += qos_from_yaml(text)
                except BagError as e:
                    raise self._error(f"topic '{topic}': {e}") from None
        return profiles

    def schema_text(self, topic: str) -> str:
        for channel in self._channels.values():
            if channel.topic == topic:
                return self._schemas[channel.schema_id].data.decode("utf-8")
        raise self._error(f"no topic '{topic}'")

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name."""
        return dict(self._metadata)

    def attachments(self, name: str | None = None) -> list[BagAttachment]:
        """The Attachment records (files carried in the bag), in file order; only those called
        ``name`` if given."""
        try:
            with self._open() as f:
                reader = SeekingReader(f, validate_crcs=True)
                return [BagAttachment(a.name, a.media_type, bytes(a.data), int(a.log_time))
                        for a in reader.iter_attachments() if name is None or a.name == name]
        except OSError as e:
            raise self._error(f"cannot read: {e.strerror or e}") from None
        except _READ_ERRORS as e:
            raise self._error(f"damaged MCAP attachment ({_first_line(e)})") from None

    @property
    def message_count(self) -> int:
        return int(self._summary.statistics.message_count)

    def message_counts(self) -> dict[str, int]:
        """Messages per topic."""
        counts: dict[str, int] = {}
        for cid, n in self._summary.statistics.channel_message_counts.items():
            topic = self._channels[cid].topic
            counts[topic] = counts.get(topic, 0) + int(n)
        return counts

    @property
    def start_time_ns(self) -> int:
        return int(self._summary.statistics.message_start_time)

    @property
    def end_time_ns(self) -> int:
        return int(self._summary.statistics.message_end_time)

    @property
    def duration_ns(self) -> int:
        """Log time of the last message minus that of the first (0 for an empty bag)."""
        return max(0, self.end_time_ns - self.start_time_ns) if self.message_count else 0

    @property
    def duration(self) -> float:
        """:attr:`duration_ns` in seconds."""
        return self.duration_ns / 1e9

    # --- messages ------------------------------------------------------------------------------
    def _select(self, topics: Iterable[str] | None) -> list[str] | None:
        """The requested topics that the bag has (topics it lacks yield nothing, as in mcap)."""
        if topics is None:
            return None
        topics = [topics] if isinstance(topics, str) else list(topics)
        known = self.topics()
        return [t for t in topics if t in known]

    def raw_messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None) -> Iterator[RawBagMessage]:
        """Serialised messages in log-time order; ``start_ns``/``end_ns`` inclusive bounds."""
        selected = self._select(topics)
        if selected == []:
            return
        for channel in self._channels.values():
            if selected is None or channel.topic in selected:
                if channel.message_encoding != "cdr":
                    raise self._error(f"topic '{channel.topic}' is encoded as "
                                      f"'{channel.message_encoding}', not cdr")
        types = {cid: self._type_of(c) for cid, c in self._channels.items()}
        try:
            with self._open() as f:
                reader = SeekingReader(f, validate_crcs=True)
                for _schema, channel, message in reader.iter_messages(
                        topics=selected, starting_at=start_ns, ending_at=end_ns,
                        log_time_order=True):
                    yield RawBagMessage(channel.topic, types[channel.id], message.data,
                                        int(message.log_time), int(message.publish_time))
        except OSError as e:
            raise self._error(f"cannot read: {e.strerror or e}") from None
        except _READ_ERRORS as e:
            raise self._error(f"damaged MCAP data ({_first_line(e)})") from None

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """``(topic, msg, log_time_ns, publish_time_ns)`` in log-time order, ``msg`` an rclpy
        message. Raises :class:`BagError` before the first message if a selected topic's type is
        not installed."""
        selected = self._select(topics)
        classes = {}
        for topic, type_name in self.topics().items():
            if selected is None or topic in selected:
                try:
                    classes[type_name] = message_class(type_name)
                except BagError as e:
                    raise self._error(f"topic '{topic}': {e}") from None
        for raw in self.raw_messages(selected, start_ns, end_ns):
            try:
                msg = deserialize_message(raw.data, classes[raw.type_name])
            except Exception as e:  # rclpy raises bare RuntimeError/others on malformed CDR
                raise self._error(f"message on '{raw.topic}' at {raw.log_time_ns} ns is not a "
                                  f"valid {raw.type_name} ({_first_line(e)})") from None
            yield BagMessage(raw.topic, msg, raw.log_time_ns, raw.publish_time_ns)

    def __repr__(self) -> str:
        return (f"BagReader('{self.path}': {self.message_count} messages, "
                f"{len(self._channels)} channels)")
