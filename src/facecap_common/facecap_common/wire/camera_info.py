"""``sensor_msgs/CameraInfo`` <-> :class:`facecap_common.camera.CameraIntrinsics`."""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo

from ..camera import CameraIntrinsics, unsupported_distortion


def camera_info_to_msg(cam: CameraIntrinsics, header) -> CameraInfo:
    msg = CameraInfo()
    msg.header = header
    msg.width, msg.height = int(cam.width), int(cam.height)
    msg.distortion_model = cam.distortion_model
    msg.d = [float(v) for v in cam.D]
    msg.k = cam.K.astype(float).ravel()
    msg.r = np.eye(3).ravel()
    msg.p = cam.P.astype(float).ravel()
    return msg


def camera_info_from_msg(msg: CameraInfo) -> CameraIntrinsics:
    """The intrinsics of a CameraInfo; ValueError (one line) for a distortion facecap does not
    model (:func:`~facecap_common.camera.unsupported_distortion`)."""
    model = msg.distortion_model or "plumb_bob"
    problem = unsupported_distortion(model, msg.d)
    if problem:
        raise ValueError(f"distortion_model: {problem}")
    return CameraIntrinsics(int(msg.width), int(msg.height), np.asarray(msg.k, float).reshape(3, 3),
                            np.asarray(msg.d, float), model)
