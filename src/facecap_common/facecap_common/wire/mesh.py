"""Layouts of the face mesh topics (the animator's output, paper section 5.2).

``/facecap/face_mesh``: ``visualization_msgs/Marker`` of type TRIANGLE_LIST in ``facecap_head``:
``points`` holds three vertices per triangle (metres), one ``color`` for the whole mesh, identity
pose, scale 1. A Marker of ~16k triangles has ~49k ``geometry_msgs/Point`` objects: building them
in Python costs ~0.4 s, so :func:`mesh_marker_cdr` writes the serialised message (plain CDR, as
``rclpy.serialization.serialize_message`` would) from a numpy array instead (~1 ms), and the node
publishes those bytes (``Publisher.publish`` accepts serialised messages).

``/facecap/face_mesh/vertices``: ``sensor_msgs/PointCloud2``, one point per model vertex in the
model's vertex order (the triangles are the model's):
    x, y, z  float32  metres, head frame
"""
from __future__ import annotations

import struct

import numpy as np
from geometry_msgs.msg import Point
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker

from .header import CDR_ENCAPSULATION_SIZE, CDR_LE, header, stamp_ns
from .pointcloud import (PointCloudLayoutError, cloud_to_points, points_to_cloud,
                         points_to_cloud_cdr)

__all__ = ["VERTICES_DTYPE", "MESH_NAMESPACE", "SKIN_RGBA", "mesh_marker_cdr", "mesh_marker",
           "mesh_marker_from_cdr", "triangle_points_from_marker", "vertices_to_cloud",
           "vertices_to_cloud_cdr", "vertices_from_cloud"]

VERTICES_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")])
MESH_NAMESPACE = "facecap_face"
SKIN_RGBA = (0.86, 0.67, 0.55, 1.0)
# Three doubles no real vertex has: they mark where the points go in the serialised template.
_SENTINEL = (-1.2345678901234567e300, 9.87654321e299, -5.5555555555e301)
_templates: dict = {}


def _template(frame_id: str, ns: str, marker_id: int, rgba) -> tuple[bytes, int, int]:
    """A serialised one-point Marker and the offsets of its points' length and first double."""
    key = (frame_id, ns, marker_id, tuple(rgba))
    hit = _templates.get(key)
    if hit is not None:
        return hit
    m = Marker()
    m.header = header(0, frame_id)
    m.ns, m.id = ns, int(marker_id)
    m.type, m.action = Marker.TRIANGLE_LIST, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in rgba)
    m.points = [Point(x=_SENTINEL[0], y=_SENTINEL[1], z=_SENTINEL[2])]
    buf = serialize_message(m)
    if ((buf[0] << 8) | buf[1]) != CDR_LE:
        raise RuntimeError("expected little-endian CDR from serialize_message")
    data_off = buf.find(struct.pack("<3d", *_SENTINEL))
    # the sequence length (uint32 1) sits just before, maybe followed by padding to 8 bytes
    len_off = buf.rfind(struct.pack("<I", 1), 0, data_off)
    if data_off < 0 or len_off < 0 or data_off - len_off > 8:
        raise RuntimeError("cannot locate Marker.points in the serialised template")
    hit = (buf, len_off, data_off)
    _templates[key] = hit
    return hit


def mesh_marker_cdr(vertices_m: np.ndarray, triangles: np.ndarray, stamp: int, frame_id: str,
                    ns: str = MESH_NAMESPACE, marker_id: int = 0, rgba=SKIN_RGBA) -> bytes:
    """The serialised TRIANGLE_LIST Marker of a mesh: vertices (V, 3) m, triangles (T, 3)."""
    buf, len_off, data_off = _template(frame_id, ns, marker_id, rgba)
    pts = np.ascontiguousarray(np.asarray(vertices_m, "<f8")[np.asarray(triangles)].reshape(-1, 3))
    stamp_bytes = struct.pack("<iI", int(stamp // 1_000_000_000), int(stamp % 1_000_000_000))
    return b"".join((buf[:CDR_ENCAPSULATION_SIZE], stamp_bytes,
                     buf[CDR_ENCAPSULATION_SIZE + 8:len_off], struct.pack("<I", len(pts)),
                     buf[len_off + 4:data_off], memoryview(pts).cast("B"), buf[data_off + 24:]))


def mesh_marker_from_cdr(data: bytes) -> Marker:
    return deserialize_message(data, Marker)


def mesh_marker(vertices_m, triangles, stamp: int, frame_id: str, **kw) -> Marker:
    """The same Marker as a message object (slow for big meshes; tests and small meshes)."""
    return mesh_marker_from_cdr(mesh_marker_cdr(vertices_m, triangles, stamp, frame_id, **kw))


def triangle_points_from_marker(msg: Marker) -> np.ndarray:
    """(T, 3, 3) triangle corners (m) of a TRIANGLE_LIST Marker."""
    if msg.type != Marker.TRIANGLE_LIST:
        raise PointCloudLayoutError(f"face_mesh Marker has type {msg.type}, expected "
                                    f"TRIANGLE_LIST ({Marker.TRIANGLE_LIST})")
    if len(msg.points) % 3:
        raise PointCloudLayoutError(f"TRIANGLE_LIST has {len(msg.points)} points, not a "
                                    f"multiple of 3")
    return np.array([(p.x, p.y, p.z) for p in msg.points], float).reshape(-1, 3, 3)


def vertices_to_cloud(vertices_m: np.ndarray, stamp: int, frame_id: str):
    """The ``face_mesh/vertices`` PointCloud2 of vertices (V, 3) m."""
    return points_to_cloud(_vertex_points(vertices_m), header(stamp, frame_id))


def vertices_to_cloud_cdr(vertices_m: np.ndarray, stamp: int, frame_id: str) -> bytes:
    """The serialised :func:`vertices_to_cloud` (what the animator publishes)."""
    return points_to_cloud_cdr(_vertex_points(vertices_m), stamp, frame_id)


def _vertex_points(vertices_m: np.ndarray) -> np.ndarray:
    v = np.asarray(vertices_m, float)
    points = np.zeros(len(v), VERTICES_DTYPE)
    points["x"], points["y"], points["z"] = v[:, 0], v[:, 1], v[:, 2]
    return points


def vertices_from_cloud(msg, n_vertices: int | None = None) -> tuple[np.ndarray, int]:
    """(vertices (V, 3) float64, stamp ns) of a ``face_mesh/vertices`` message."""
    p = cloud_to_points(msg, VERTICES_DTYPE)
    if n_vertices is not None and len(p) != n_vertices:
        raise PointCloudLayoutError(f"face_mesh/vertices has {len(p)} points, the model "
                                    f"{n_vertices} vertices")
    return np.stack([p["x"], p["y"], p["z"]], 1).astype(float), stamp_ns(msg.header)
