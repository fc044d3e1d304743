"""numpy structured arrays <-> ``sensor_msgs/PointCloud2`` (unorganised, height 1, little endian)."""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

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


def cloud_to_points(msg: PointCloud2, required: np.dtype | None = None) -> np.ndarray:
    """Unpack a PointCloud2 into a structured array.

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
    raw = np.frombuffer(bytes(msg.data), dtype=dt, count=count)
    if required is None:
        return raw
    out = np.empty(count, dtype=required)
    for name in required.names:
        if name not in raw.dtype.names:
            raise PointCloudLayoutError(f"field '{name}' is missing (has: {', '.join(names)})")
        out[name] = raw[name]
    return out
