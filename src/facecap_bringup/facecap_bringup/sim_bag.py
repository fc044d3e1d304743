"""The synthetic capture (:mod:`facecap_sim`) as an MCAP bag: images, camera_info and ground truth, per frame.

Topics (absolute, the ``/facecap`` namespace; layouts from :mod:`facecap_common.wire`):
    /facecap/image_raw/compressed         sensor_msgs/CompressedImage (jpeg)
    /facecap/camera_info                  sensor_msgs/CameraInfo
    /facecap/ground_truth/markers_3d      PointCloud2, metres, camera optical frame
    /facecap/ground_truth/head_pose       PoseStamped, head frame in the camera frame, metres
    /facecap/ground_truth/markers_2d      PointCloud2, one point per marker per view; status
                                          MEASURED where visible, LOST elsewhere
All messages of a frame carry the frame stamp as header stamp, log time and publish time.
"""
from __future__ import annotations

import numpy as np

from facecap_common import qos, topics
from facecap_common.bag import BagWriter
from facecap_common.wire.camera_info import camera_info_to_msg
from facecap_common.wire.header import header
from facecap_common.wire.image import compressed_to_msg
from facecap_common.stages import Markers2D
from facecap_common.wire.markers import (markers_2d_to_msg, markers_3d_from_positions,
                                         markers_3d_to_msg)
from facecap_common.wire.pose import pose_to_msg


def _topic(name: str) -> str:
    return f"{topics.NAMESPACE}/{name}"


class TruthBagWriter:
    """A frame sink of :func:`facecap_sim.capture.simulate` for the capture of ``cfg`` (a
    :class:`facecap_sim.config.SimConfig`): writes one frame at a time, :meth:`close` at the end."""

    def __init__(self, path, cfg):
        from facecap_sim.rig import build_rig

        self.rig = build_rig(cfg.rig, distortion=cfg.distortion)
        self.quality = int(cfg.bag_jpeg_quality)
        self.path = path
        self._bag: BagWriter | None = None      # opened on the first frame, after simulate()
                                                # created the output folder

    def write_frame(self, stamp_ns: int, image: np.ndarray, truth) -> None:
        """Record the frame's image (H, W, 3) uint8 BGR and its :class:`facecap_sim.capture.FrameTruth`."""
        cam = topics.CAMERA_FRAME
        if self._bag is None:
            self._bag = BagWriter(self.path)
        w = self._bag.write
        w(_topic(topics.IMAGE_COMPRESSED),
          compressed_to_msg(image, header(stamp_ns, cam), "jpeg", self.quality),
          stamp_ns, stamp_ns, qos.IMAGE_QOS)
        w(_topic(topics.CAMERA_INFO), camera_info_to_msg(self.rig.camera, header(stamp_ns, cam)),
          stamp_ns, stamp_ns, qos.LATCHED_QOS)
        m3 = markers_3d_from_positions(np.asarray(truth.X) / 1000.0)
        w(_topic(topics.GT_MARKERS_3D), markers_3d_to_msg(m3, header(stamp_ns, cam)),
          stamp_ns, stamp_ns, qos.DATA_QOS)
        w(_topic(topics.GT_HEAD_POSE),
          pose_to_msg(truth.R, np.asarray(truth.t) / 1000.0, header(stamp_ns, cam)),
          stamp_ns, stamp_ns, qos.DATA_QOS)
        m2 = Markers2D.from_truth(truth.uv, truth.visible, stamp_ns=stamp_ns)
        w(_topic(topics.GT_MARKERS_2D), markers_2d_to_msg(m2, cam),
          stamp_ns, stamp_ns, qos.DATA_QOS)

    def close(self) -> None:
        if self._bag is not None:
            self._bag.close()
