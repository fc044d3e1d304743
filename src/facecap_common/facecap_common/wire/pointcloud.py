"""numpy structured arrays <-> ``sensor_msgs/PointCloud2`` (unorganised, height 1, little endian).

Two paths with the same result: message objects (:func:`points_to_cloud`, :func:`cloud_to_points`)
and serialised messages (:func:`points_to_cloud_cdr` writes the bytes ``serialize_message`` would
of the same cloud; :func:`cloud_from_cdr` reads such bytes, e.g. from a ``raw=True``
subscription, into a :class:`CloudView` that every ``*_from_msg`` of the topic layouts takes like
a message). The nodes use the serialised path: building a PointCloud2 in Python (a PointField
object per field, the Header), and rclpy converting it to C and back, cost more per message than
the stages' own work (docs/performance.md, "Node overhead").

CDR of a PointCloud2 (plain CDR, little endian, as rmw_fastrtps writes it; every field aligned to
its size relative to the body, which starts after the 4-byte encapsulation header):
``stamp`` (int32 sec, uint32 nanosec), ``frame_id`` (uint32 length with the NUL, chars, NUL),
``height``, ``width`` (uint32), ``fields`` (uint32 count, then per field: ``name`` string,
``offset`` uint32, ``datatype`` uint8, ``count`` uint32), ``is_bigendian`` (uint8),
``point_step``, ``row_step`` (uint32), ``data`` (uint32 length, bytes), ``is_dense`` (uint8).
"""
from __future__ import annotations

import struct
from typing import NamedTuple

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from .header import CDR_LE, CdrReader

# PointField datatype <-> numpy dtype (sensor_msgs/PointField constants).
_TO_NUMPY = {
    PointField.INT8: np.dtype("i1"), PointField.UINT8: np.dtype("u1"),
    PointField.INT16: np.dtype("<i2"), PointField.UINT16: np.dtype("<u2"),
    PointField.INT32: np.dtype("<i4"), PointField.UINT32: np.dtype("<u4"),
    PointField.FLOAT32: np.dtype("<f4"), PointField.FLOAT64: np.dtype("<f8"),
}
_FROM_NUMPY = {v.newbyteorder("<") if v.itemsize > 1 else v: k for k, v in _TO_NUMPY.items()}


class PointCloudLayoutError(ValueError):
    """A PointCloud2 message does not carry the fields a topic's layout requires."""


def points_to_cloud(points: np.ndarray, header) -> PointCloud2:
    """Pack a 1-D structured array (one record per point) into a PointCloud2."""
    points = np.ascontiguousarray(points)
    fields = []
    for name in points.dtype.names:
        dt, offset = points.dtype.fields[name][:2]
        key = dt.newbyteorder("<") if dt.itemsize > 1 else dt
        if key not in _FROM_NUMPY:
            raise TypeError(f"field '{name}': dtype {dt} has no PointField equivalent")
        fields.append(PointField(name=name, offset=offset, datatype=_FROM_NUMPY[key], count=1))
    msg = PointCloud2()
    msg.header = header
    msg.height = 1
    msg.width = int(points.shape[0])
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = points.dtype.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = True
    msg.data = points.tobytes()  # bytes, not an array: ~1000x faster assignment (PLATFORM.md)
    return msg


def cloud_to_points(msg, required: np.dtype | None = None) -> np.ndarray:
    """Unpack a PointCloud2 (or a :class:`CloudView`) into a structured array.

    With ``required``, the result has exactly that dtype (fields converted by name) and a message
    lacking one of its fields raises :class:`PointCloudLayoutError` naming the field.
    """
    if msg.is_bigendian:
        raise PointCloudLayoutError("big-endian PointCloud2 is not supported")
    count = int(msg.width) * int(msg.height)
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _TO_NUMPY or f.count != 1:
            continue
        names.append(f.name)
        formats.append(_TO_NUMPY[f.datatype])
        offsets.append(f.offset)
    if count and msg.point_step < max((o + fm.itemsize for o, fm in zip(offsets, formats)),
                                      default=0):
        raise PointCloudLayoutError(f"point_step {msg.point_step} is smaller than its fields")
    if len(msg.data) < count * msg.point_step:
        raise PointCloudLayoutError(f"data holds {len(msg.data)} bytes, expected "
                                    f"{count * msg.point_step} for {count} points")
    dt = np.dtype({"names": names, "formats": formats, "offsets": offsets,
                   "itemsize": max(msg.point_step, 1)})
    data = msg.data if isinstance(msg.data, (bytes, memoryview)) else bytes(msg.data)
    raw = np.frombuffer(data, dtype=dt, count=count)
    if required is None:
        return raw
    out = np.empty(count, dtype=required)
    for name in required.names:
        if name not in raw.dtype.names:
            raise PointCloudLayoutError(f"field '{name}' is missing (has: {', '.join(names)})")
        out[name] = raw[name]
    return out


# ------------------------------------------------------------------------------ serialised
# The encapsulation header of little-endian plain CDR (identifier, then 2 option bytes).
_ENCAPSULATION = struct.pack(">HH", CDR_LE, 0)
_U32 = struct.Struct("<I")
_fields_cdr: dict = {}


class Field(NamedTuple):
    """One ``sensor_msgs/PointField`` of a :class:`CloudView`."""

    name: str
    offset: int
    datatype: int
    count: int


class CloudView(NamedTuple):
    """A serialised PointCloud2, read (:func:`cloud_from_cdr`): the message's attributes, with
    ``header`` a ``std_msgs/Header`` and ``data`` a memoryview of the serialised bytes."""

    header: object
    height: int
    width: int
    fields: list
    is_bigendian: bool
    point_step: int
    row_step: int
    data: memoryview
    is_dense: bool


def _cdr_string(text: str, pos: int) -> bytes:
    """A CDR string (uint32 length with the NUL, chars, NUL) at body offset ``pos`` (4-aligned
    first: the padding is included)."""
    raw = text.encode()
    return b"\0" * (-pos % 4) + _U32.pack(len(raw) + 1) + raw + b"\0"


def _fields_block(dtype: np.dtype, pos: int) -> bytes:
    """The ``fields`` sequence of ``dtype``'s fields at body offset ``pos`` (cached)."""
    key = (dtype, pos)
    hit = _fields_cdr.get(key)
    if hit is not None:
        return hit
    out = bytearray()

    def align(n):
        out.extend(b"\0" * (-(pos + len(out)) % n))
    align(4)
    out += _U32.pack(len(dtype.names))
    for name in dtype.names:
        dt, offset = dtype.fields[name][:2]
        k = dt.newbyteorder("<") if dt.itemsize > 1 else dt
        if k not in _FROM_NUMPY:
            raise TypeError(f"field '{name}': dtype {dt} has no PointField equivalent")
        out += _cdr_string(name, pos + len(out))
        align(4)
        out += struct.pack("<IB", offset, _FROM_NUMPY[k])
        align(4)
        out += _U32.pack(1)
    hit = _fields_cdr[key] = bytes(out)
    return hit


def points_to_cloud_cdr(points: np.ndarray, stamp_ns: int, frame_id: str,
                        is_dense: bool = True) -> bytes:
    """The serialised PointCloud2 of a 1-D structured array: the bytes
    ``serialize_message(points_to_cloud(points, header(stamp_ns, frame_id)))`` gives (with
    ``is_dense`` set), written from numpy; publish them with ``Publisher.publish``."""
    points = np.ascontiguousarray(points)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    parts = [_ENCAPSULATION, struct.pack("<iI", sec, nanosec)]
    pos = 8
    name = _cdr_string(frame_id, pos)
    parts.append(name)
    pos += len(name)
    pad = -pos % 4
    parts.append(b"\0" * pad + struct.pack("<II", 1, points.shape[0]))
    pos += pad + 8
    fields = _fields_block(points.dtype, pos)
    parts.append(fields)
    pos += len(fields) + 1                            # + is_bigendian
    step = points.dtype.itemsize
    parts.append(b"\0" + b"\0" * (-pos % 4)
                 + struct.pack("<III", step, step * points.shape[0], step * points.shape[0]))
    parts.append(memoryview(points).cast("B"))
    parts.append(b"\1" if is_dense else b"\0")
    return b"".join(parts)


def cloud_from_cdr(data) -> CloudView:
    """Read a serialised PointCloud2 (little- or big-endian plain CDR); raises
    :class:`PointCloudLayoutError` (one line) when the bytes are not one."""
    r = CdrReader(data, "PointCloud2", PointCloudLayoutError)
    hdr = r.header()
    height, width = r.take("II")
    (n_fields,) = r.take("I")
    if n_fields > len(r.view):
        raise PointCloudLayoutError("serialised PointCloud2: field count past the end")
    fields = []
    for _ in range(n_fields):
        name = r.string()
        offset, datatype = r.take("IB")
        (count,) = r.take("I")
        fields.append(Field(name, offset, datatype, count))
    (is_bigendian,) = r.take("B", 1)
    point_step, row_step, n_data = r.take("III")
    points = r.data(n_data, following=1)
    (is_dense,) = r.take("B", 1)
    return CloudView(hdr, height, width, fields, bool(is_bigendian), point_step, row_step,
                     points, bool(is_dense))
