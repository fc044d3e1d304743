"""``/facecap/mirrors``: the two mirror planes as a ``visualization_msgs/MarkerArray`` (latched).

One CUBE marker per mirror, ``ns`` "facecap_mirrors", ``id`` the view index (1 mirror_left,
2 mirror_right), ``text`` the view name, in the camera optical frame: a thin slab (scale
``size_m`` x ``size_m`` x ``THICKNESS_M``) whose local z axis is the plane normal u (c < 0) and
whose centre lies on the plane ``u . x = d`` (paper eq. 4), so a viewer draws the mirror and a
reader recovers u (the orientation's z axis) and d (``u . position``). The centre is the plane
point nearest to ``centre_hint`` (e.g. the face), or to the camera when none is given.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..session import VIEWS
from ..stages import Mirror
from .pointcloud import PointCloudLayoutError

NAMESPACE = "facecap_mirrors"
SIZE_M = 0.25            # drawn extent of each plane (the glass size is not estimated)
THICKNESS_M = 0.002
RGBA = (0.6, 0.8, 1.0, 0.35)


def _rotation_with_z(u: np.ndarray) -> np.ndarray:
    """A rotation matrix whose third column is u."""
    helper = np.array([0.0, 1.0, 0.0]) if abs(u[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, u)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(u, x), u])


def mirrors_to_msg(mirrors, header, centre_hint=None, size_m: float = SIZE_M) -> MarkerArray:
    """The MarkerArray of a tuple of :class:`~facecap_common.stages.Mirror`."""
    from scipy.spatial.transform import Rotation

    out = MarkerArray()
    hint = np.zeros(3) if centre_hint is None else np.asarray(centre_hint, float)
    for m in mirrors:
        u = np.asarray(m.u, float)
        c = hint - (u @ hint - m.d_m) * u
        x, y, z, w = Rotation.from_matrix(_rotation_with_z(u)).as_quat()
        mk = Marker(header=header, ns=NAMESPACE, id=VIEWS.index(m.view), type=Marker.CUBE,
                    action=Marker.ADD, text=m.view,
                    pose=Pose(position=Point(x=float(c[0]), y=float(c[1]), z=float(c[2])),
                              orientation=Quaternion(x=float(x), y=float(y), z=float(z),
                                                     w=float(w))),
                    scale=Vector3(x=size_m, y=size_m, z=THICKNESS_M),
                    color=ColorRGBA(r=RGBA[0], g=RGBA[1], b=RGBA[2], a=RGBA[3]))
        out.markers.append(mk)
    return out


def mirrors_from_msg(msg: MarkerArray) -> tuple[Mirror, ...]:
    """The planes of a ``mirrors`` MarkerArray (residual not on the wire: NaN)."""
    from scipy.spatial.transform import Rotation

    out = []
    for mk in msg.markers:
        if mk.ns != NAMESPACE or not 0 < mk.id < len(VIEWS):
            raise PointCloudLayoutError(f"mirrors: marker ns {mk.ns!r} id {mk.id} is not a "
                                        f"facecap mirror plane")
        o, p = mk.pose.orientation, mk.pose.position
        u = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()[:, 2]
        out.append(Mirror(VIEWS[mk.id], u, float(u @ [p.x, p.y, p.z])))
    return tuple(out)
