"""``std_msgs/Header`` from integer nanoseconds, and back; the stamp of a serialised message;
:class:`CdrReader`, the field-by-field reader of a serialised message that the wire modules
parse raw subscriptions with."""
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


class CdrReader:
    """Reads a serialised message (plain CDR, either byte order) field by field, each aligned to
    its size relative to the body after the encapsulation header. ``what`` names the message in
    errors, which are ``error`` (a one-line exception class of the calling wire module)."""

    def __init__(self, data, what: str, error: type[Exception]):
        view = memoryview(data).cast("B")
        if len(view) < CDR_ENCAPSULATION_SIZE or view[0] != 0 or view[1] not in (0, 1):
            raise error(f"not a plain-CDR serialised {what}")
        self.view, self.what, self.error = view, what, error
        self._order = "<" if view[1] == 1 else ">"
        self._pos = 0                                   # in the body

    def take(self, fmt: str, align: int = 4) -> tuple:
        """The next values of the struct format ``fmt`` (no padding inside), aligned to
        ``align`` bytes."""
        self._pos += -self._pos % align
        fmt = self._order + fmt
        try:
            values = struct.unpack_from(fmt, self.view, CDR_ENCAPSULATION_SIZE + self._pos)
        except struct.error:
            raise self.error(f"serialised {self.what} is truncated") from None
        self._pos += struct.calcsize(fmt)
        return values

    def string(self) -> str:
        """The next string (uint32 length including the NUL, the bytes, the NUL)."""
        (n,) = self.take("I")
        start = CDR_ENCAPSULATION_SIZE + self._pos
        if n < 1 or start + n > len(self.view):
            raise self.error(f"serialised {self.what}: a string runs past the end")
        self._pos += n
        return bytes(self.view[start:start + n - 1]).decode(errors="replace")

    def header(self) -> Header:
        """The next ``std_msgs/Header``."""
        sec, nanosec = self.take("iI")
        return header(sec * 1_000_000_000 + nanosec, self.string())

    def data(self, n: int, following: int = 0) -> memoryview:
        """The next ``n`` bytes of a sequence whose length was just read (a view, no copy);
        ``following`` bytes must come after it."""
        start = CDR_ENCAPSULATION_SIZE + self._pos
        if start + n + following > len(self.view):
            raise self.error(f"serialised {self.what}: data of {n} bytes runs past the end")
        self._pos += n
        return self.view[start:start + n]
