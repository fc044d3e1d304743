"""``std_msgs/Header`` from integer nanoseconds, and back; the stamp of a serialised message."""
import struct

from builtin_interfaces.msg import Time
from std_msgs.msg import Header

# CDR encapsulation identifiers (first two bytes of a serialised message, big endian) of plain
# CDR, the representation rmw_fastrtps uses: 0x0000 big-endian, 0x0001 little-endian.
CDR_BE, CDR_LE = 0x0000, 0x0001
# The encapsulation header: 2 bytes identifier + 2 bytes options; the message body follows.
CDR_ENCAPSULATION_SIZE = 4
_STAMP = struct.Struct("iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec


def header(stamp_ns: int, frame_id: str) -> Header:
    h = Header()
    h.stamp = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    h.frame_id = frame_id
    return h


def stamp_ns(h: Header) -> int:
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)


def stamp_ns_from_cdr(data: bytes) -> int | None:
    """``header.stamp`` in ns of a serialised message whose FIRST field is a ``std_msgs/Header``.

    The bytes are the CDR a DDS reader receives (what ``rclpy.serialization.serialize_message``
    returns): a 4-byte encapsulation header (identifier :data:`CDR_BE` or :data:`CDR_LE`, then 2
    option bytes), then the Header, whose first field ``stamp`` (builtin_interfaces/Time) is an
    int32 ``sec`` and a uint32 ``nanosec``, at body offset 0 (already 4-aligned), in the byte
    order the identifier names. The caller checks the type; ``None`` when the data is too short,
    not plain CDR, or the stamp is before 1970.
    """
    if len(data) < CDR_ENCAPSULATION_SIZE + _STAMP.size:
        return None
    kind = (data[0] << 8) | data[1]
    if kind not in (CDR_BE, CDR_LE):
        return None
    sec, nanosec = struct.unpack_from(("<" if kind == CDR_LE else ">") + _STAMP.format, data,
                                      CDR_ENCAPSULATION_SIZE)
    ns = sec * 1_000_000_000 + nanosec
    return ns if ns >= 0 else None


def cdr_with_stamp(data: bytes, stamp: int) -> bytes:
    """A serialised message whose FIRST field is a ``std_msgs/Header`` (little-endian plain CDR,
    :data:`CDR_LE`) with ``header.stamp`` set to ``stamp`` ns: a message packed ahead of its
    publish time gets its stamp at the last moment (one copy of the bytes)."""
    if len(data) < CDR_ENCAPSULATION_SIZE + _STAMP.size or ((data[0] << 8) | data[1]) != CDR_LE:
        raise ValueError("not a little-endian plain-CDR message with a header")
    return b"".join((data[:CDR_ENCAPSULATION_SIZE],
                     struct.pack("<" + _STAMP.format, *divmod(int(stamp), 1_000_000_000)),
                     data[CDR_ENCAPSULATION_SIZE + _STAMP.size:]))
