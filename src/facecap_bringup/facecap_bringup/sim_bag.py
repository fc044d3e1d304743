"""The synthetic capture (:mod:`facecap_sim`) as an MCAP bag: images, camera_info and ground truth, per frame.

Topics (absolute, the ``/facecap`` namespace; layouts from :mod:`facecap_common.wire`):
    /facecap/image_raw/compressed         sensor_msgs/CompressedImage (jpeg)
    /facecap/camera_info                  sensor_msgs/CameraInfo
    /facecap/ground_truth/markers_3d      PointCloud2, metres, camera optical frame
    /facecap/ground_truth/head_pose       PoseStamped, head frame in the camera frame, metres
    /facecap/ground_truth/markers_2d      PointCloud2, one point per marker per view; status
                                          MEASURED where visible, LOST elsewhere
All messages of a frame carry the frame stamp as header stamp, log time and publish time.

The bag carries its session (:mod:`facecap_common.bag.session`): the ``session.yaml`` attachment
(camera inline, no source: the bag is the source), and the same session is written beside the bag
as ``<bag stem>.session.yaml`` with ``source.uri`` naming the bag, so either runs with no other
file. A ``facecap_sim`` metadata record names the rig preset, seed and frame count.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from facecap_common import qos, topics
from facecap_common.bag import BagWriter
from facecap_common.bag.session import attach_session, self_contained, session_yaml
from facecap_common.wire.camera_info import camera_info_to_msg
from facecap_common.wire.header import header
from facecap_common.wire.image import compressed_to_msg
from facecap_common.stages import Markers2D
from facecap_common.wire.markers import (markers_2d_to_msg, markers_3d_from_positions,
                                         markers_3d_to_msg)
from facecap_common.wire.pose import pose_to_msg

SESSION_SUFFIX = ".session.yaml"


def _topic(name: str) -> str:
    return f"{topics.NAMESPACE}/{name}"


def session_path(bag_path) -> Path:
    """Where the session beside a bag goes: ``take.mcap`` -> ``take.session.yaml``."""
    bag_path = Path(bag_path)
    return bag_path.with_name(bag_path.stem + SESSION_SUFFIX)


class TruthBagWriter:
    """A frame sink of :func:`facecap_sim.capture.simulate` for the capture of ``cfg`` (a
    :class:`facecap_sim.config.SimConfig`): :meth:`write_frame` per frame, :meth:`write_session`
    once, :meth:`close` at the end."""

    def __init__(self, path, cfg):
        from facecap_sim.rig import build_rig

        self.rig = build_rig(cfg.rig, distortion=cfg.distortion)
        self.cfg = cfg
        self.quality = int(cfg.bag_jpeg_quality)
        self.path = Path(path)
        self._first_stamp_ns = 0
        self._bag: BagWriter | None = None      # opened on the first frame, after simulate()
                                                # created the output folder

    @property
    def outputs(self) -> list[Path]:
        """The files this sink writes: the bag and the session beside it."""
        return [self.path, session_path(self.path)]

    def write_frame(self, stamp_ns: int, image: np.ndarray, truth) -> None:
        """Record the frame's image (H, W, 3) uint8 BGR and its :class:`facecap_sim.capture.FrameTruth`."""
        cam = topics.CAMERA_FRAME
        if self._bag is None:
            self._bag = BagWriter(self.path)
            self._first_stamp_ns = int(stamp_ns)
            self._bag.add_metadata("facecap_sim", {"rig": self.cfg.rig.name,
                                                   "seed": self.cfg.seed,
                                                   "frames": self.cfg.frames})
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

    def write_session(self, session: dict) -> None:
        """Carry the capture's self-contained session (camera inline, no source) in the bag as
        its ``session.yaml`` attachment, and write it beside the bag naming the bag as source."""
        if self._bag is None:
            return
        attach_session(self._bag, session, log_time_ns=self._first_stamp_ns)
        beside = self_contained(session)
        beside["source"] = {"uri": self.path.name} | beside["source"]
        header_lines = (f"# facecap session of {self.path.name}, written by `facecap sim` "
                        f"(rig {self.cfg.rig.name}, seed {self.cfg.seed})\n"
                        f"# the bag carries the same session (attachment session.yaml)\n")
        session_path(self.path).write_text(session_yaml(beside, header_lines))

    def close(self) -> None:
        if self._bag is not None:
            self._bag.close()
