"""Head rotation as the yaw, pitch and roll of the subject, from the head pose (paper section 4.2).

The head pose R (3, 3) maps the head frame into the camera frame (``x_cam = R x_head + t``); the
head frame has the camera's axes at the neutral frame (``facecap_head``: x toward the image
right = the subject's left, y down, z away from the camera, the face looking toward -z), so R is
the head's rotation away from its neutral orientation.

The angles here are those of the *subject's body frame* of REP 103 (x forward, y left, z up):
:data:`SUBJECT_FROM_HEAD` takes head-frame coordinates into it, and

- yaw   > 0: the subject turns to their left (counter-clockwise seen from above),
- pitch > 0: the subject looks down (nose down),
- roll  > 0: the subject tilts the head toward their right shoulder,

intrinsic z-y'-x'' (yaw, then pitch, then roll), radians. Each protocol converts from these
(:mod:`.livelink` to Unreal's signs, :mod:`.vmc` to Unity's axes, :mod:`.retarget` uses them as is).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

#: Rows: the subject's forward (-z_head), left (+x_head) and up (-y_head) in head coordinates.
SUBJECT_FROM_HEAD = np.array([[0.0, 0.0, -1.0],
                              [1.0, 0.0, 0.0],
                              [0.0, -1.0, 0.0]])
HEAD_ANGLE_NAMES = ("head_yaw", "head_pitch", "head_roll")


def head_ypr(R: np.ndarray) -> np.ndarray:
    """(3,) yaw, pitch, roll (radians, REP 103 subject frame, see above) of the head pose R."""
    Rs = SUBJECT_FROM_HEAD @ np.asarray(R, float) @ SUBJECT_FROM_HEAD.T
    return Rotation.from_matrix(Rs).as_euler("ZYX")


def head_rotation(ypr) -> np.ndarray:
    """The head pose rotation R (3, 3) of yaw, pitch, roll (the inverse of :func:`head_ypr`)."""
    Rs = Rotation.from_euler("ZYX", np.asarray(ypr, float)).as_matrix()
    return SUBJECT_FROM_HEAD.T @ Rs @ SUBJECT_FROM_HEAD
