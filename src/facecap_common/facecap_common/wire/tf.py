"""``/tf``: ``tf2_msgs/TFMessage`` of the head frame in the camera frame.

The transform ``facecap_camera_optical -> facecap_head`` is the head pose (x_cam = R x_head + t).
The tf2_msgs wheel is not part of every install (it is not among the PyPI ROS wheels facecap
pins): :func:`tf_available` says whether /tf can be published; head_pose carries the same pose.
"""
from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3


def tf_available() -> bool:
    try:
        import tf2_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


def transform_stamped(R: np.ndarray, t: np.ndarray, header, child_frame_id: str
                      ) -> TransformStamped:
    """The TransformStamped of pose (R, t metres): parent ``header.frame_id`` -> child."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    t = np.asarray(t, float)
    return TransformStamped(header=header, child_frame_id=child_frame_id,
                            transform=Transform(translation=Vector3(x=float(t[0]), y=float(t[1]),
                                                                    z=float(t[2])),
                                                rotation=Quaternion(x=float(x), y=float(y),
                                                                    z=float(z), w=float(w))))


def tf_message(transforms):
    """A ``tf2_msgs/TFMessage`` of TransformStamped messages (ImportError without tf2_msgs)."""
    from tf2_msgs.msg import TFMessage

    return TFMessage(transforms=list(transforms))
