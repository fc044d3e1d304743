"""Checking a bag, and recovering the complete chunks of one whose writer was killed.

A recorder killed with SIGKILL (or a power cut, a full disk) leaves an MCAP file without summary
and footer: seeking readers (:class:`~facecap_common.bag.BagReader`, ``mcap``'s ``make_reader``,
``rosbags``, ``ros2 bag``) refuse it, although every chunk written before the kill is intact on
disk (the recorder flushes its chunk every ``recorder_node.FLUSH_PERIOD_S``). :func:`recover`
reads the file front to back (``mcap``'s ``StreamReader``, the non-seeking path) and rewrites every
message of every complete chunk, with the file's schemas, channels (and their QoS metadata),
metadata and attachment records, into a new bag with a summary. It stops at the first record that
is cut short or damaged: what follows it cannot be trusted.

    facecap bag check capture.mcap
    facecap bag recover capture.mcap -o fixed.mcap
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Attachment, Channel, DataEnd, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from ..errors import BagError
from .reader import MAGIC, BagReader, _first_line
from .writer import LIBRARY, PROFILE

# Recovered bags are zstd compressed (smallest; recovery is offline) in chunks of this size.
RECOVER_CHUNK_BYTES = 4 * 1024 * 1024


@dataclass
class ScanResult:
    """What a front-to-back read of a bag found."""

    messages: int = 0                       #: messages in complete chunks
    per_topic: dict = field(default_factory=dict)
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    complete: bool = False                  #: the file ended with a footer
    stopped_at: str | None = None           #: why reading stopped early (cut short, damaged);
    #: ``None`` also when the file ends right after a complete record (a writer killed after a
    #: flush, or cut back to one after a write error)
    start_ns: int | None = None
    end_ns: int | None = None


def _records(path: Path, result: ScanResult):
    """The records of the data section, in file order; sets ``result.complete`` or
    ``result.stopped_at``."""
    end_of_last = 0   # file offset just after the last complete record (or chunk)
    size = 0
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if f.read(len(MAGIC)) != MAGIC:
                raise BagError(f"bag '{path}': not an MCAP file (bad magic bytes at the start)")
            f.seek(0)
            reader = StreamReader(f, validate_crcs=True)
            for record in reader.records:
                end_of_last = f.tell()
                if isinstance(record, (DataEnd, Footer)):
                    result.complete = True
                    return
                yield record
            end_of_last = f.tell()
    except OSError as e:
        raise BagError(f"bag '{path}': cannot read ({e.strerror or e})") from None
    except Exception as e:  # noqa: BLE001 - mcap raises EndOfFile, McapError, struct.error...
        result.stopped_at = _first_line(e)
    if result.stopped_at and "EndOfFile" in result.stopped_at:
        result.stopped_at = (None if end_of_last == size else
                             f"the file is cut short {size - end_of_last} bytes into a record")


def scan(path) -> ScanResult:
    """Count what :func:`recover` would keep, without writing anything."""
    path = Path(path)
    result = ScanResult()
    channels: dict[int, str] = {}
    for record in _records(path, result):
        _count(record, result, channels)
    return result


def _count(record, result: ScanResult, channels: dict) -> None:
    if isinstance(record, Message):
        result.messages += 1
        topic = channels.get(record.channel_id, f"channel {record.channel_id}")
        result.per_topic[topic] = result.per_topic.get(topic, 0) + 1
        t = int(record.log_time)
        result.start_ns = t if result.start_ns is None else min(result.start_ns, t)
        result.end_ns = t if result.end_ns is None else max(result.end_ns, t)
    elif isinstance(record, Channel):
        if record.id not in channels:
            result.channels += 1
        channels[record.id] = record.topic
    elif isinstance(record, Schema):
        result.schemas += 1
    elif isinstance(record, Metadata):
        result.metadata += 1
    elif isinstance(record, Attachment):
        result.attachments += 1


def recover(src, dst, *, force: bool = False) -> ScanResult:
    """Rewrite every complete message of ``src`` into a valid bag ``dst`` (with summary).

    Schemas, channels (with their metadata: QoS, type hash), metadata and attachments are kept
    as they are. Raises :class:`BagError` when ``src`` is not an MCAP file or has no complete
    message at all; ``dst`` must not exist unless ``force`` (it is written to a temporary name
    first, so a failed recovery leaves nothing behind).
    """
    from ..outputs import check_output

    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise BagError(f"bag '{src}': recover into a new file (-o FIXED.mcap), not onto itself")
    check_output(dst, force, "recovered bag")
    tmp = dst.with_name(f".{dst.name}.partial")
    result = ScanResult()
    channels: dict[int, str] = {}
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    profile, library = PROFILE, LIBRARY
    try:
        with open(tmp, "wb") as out:
            writer = None
            for record in _records(src, result):
                if isinstance(record, Header):
                    profile = record.profile or PROFILE
                    library = f"{LIBRARY}, recovered from {record.library or 'unknown'}"
                    continue
                if writer is None:
                    writer = Writer(out, chunk_size=RECOVER_CHUNK_BYTES,
                                    compression=CompressionType.ZSTD)
                    writer.start(profile=profile, library=library)
                _count(record, result, channels)
                if isinstance(record, Schema) and record.id not in schema_ids:
                    schema_ids[record.id] = writer.register_schema(
                        name=record.name, encoding=record.encoding, data=record.data)
                elif isinstance(record, Channel) and record.id not in channel_ids:
                    channel_ids[record.id] = writer.register_channel(
                        topic=record.topic, message_encoding=record.message_encoding,
                        schema_id=schema_ids.get(record.schema_id, 0),
                        metadata=dict(record.metadata))
                elif isinstance(record, Message):
                    if record.channel_id not in channel_ids:
                        result.messages -= 1   # a message before its channel: not usable
                        continue
                    writer.add_message(channel_ids[record.channel_id], log_time=record.log_time,
                                       data=record.data, publish_time=record.publish_time,
                                       sequence=record.sequence)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
                elif isinstance(record, Attachment):
                    writer.add_attachment(create_time=record.create_time,
                                          log_time=record.log_time, name=record.name,
                                          media_type=record.media_type, data=record.data)
            if writer is None or result.messages == 0:
                why = f" ({result.stopped_at})" if result.stopped_at else ""
                raise BagError(f"bag '{src}': no complete message to recover{why}")
            writer.finish()
        os.replace(tmp, dst)
    except OSError as e:
        raise BagError(f"cannot write recovered bag '{dst}': {e.strerror or e}") from None
    finally:
        tmp.unlink(missing_ok=True)
    BagReader(dst)   # the result must open with the seeking reader
    return result


def check(path) -> tuple[bool, str]:
    """``(ok, one line)``: whether ``path`` opens as a complete bag, and a summary or the problem
    with what :func:`recover` could save."""
    path = Path(path)
    try:
        reader = BagReader(path)
    except BagError as e:
        if not path.is_file():
            return False, str(e)
        found = scan(path)
        if found.messages:
            span = (found.end_ns - found.start_ns) / 1e9
            return False, (f"{e}; {found.messages} messages ({span:.2f} s) in complete chunks "
                           f"can be recovered")
        return False, f"{e}; no complete message to recover"
    counts = reader.message_counts()
    topics = ", ".join(f"{t} {n}" for t, n in counts.items()) or "no topics"
    return True, (f"bag '{path}': ok, {reader.message_count} messages, "
                  f"{reader.duration:.2f} s ({topics})")
