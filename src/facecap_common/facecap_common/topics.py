"""Topic names (relative: nodes run in the ``/facecap`` namespace), frame ids and QoS profiles."""
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

NAMESPACE = "/facecap"

IMAGE_RAW = "image_raw"
IMAGE_COMPRESSED = "image_raw/compressed"
CAMERA_INFO = "camera_info"
MARKERS_2D = "markers_2d"
MARKERS_3D = "markers_3d"
HEAD_POSE = "head_pose"
FACIAL_MOTION = "facial_motion"
MIRRORS = "mirrors"
FACE_MESH = "face_mesh"
FACE_MESH_VERTICES = "face_mesh/vertices"
DIAGNOSTICS = "/diagnostics"
# Ground truth published / recorded by the synthetic rig (same layouts as the measured topics).
GT_MARKERS_2D = "ground_truth/markers_2d"
GT_MARKERS_3D = "ground_truth/markers_3d"
GT_HEAD_POSE = "ground_truth/head_pose"

CAMERA_FRAME = "facecap_camera_optical"
HEAD_FRAME = "facecap_head"

# Images: reliable with a short queue. With the shipped Fast DDS profile (large shared-memory
# segments) reliable delivery of 720x480 and 1080p frames costs a few ms; see docs/transport.md.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Small per-frame topics: reliable, short history.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Per-session constants (camera_info, mirror planes): latched for late joiners.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
