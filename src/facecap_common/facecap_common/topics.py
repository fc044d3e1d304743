"""Topic names (relative: nodes run in the ``/facecap`` namespace) and frame ids; no rclpy here
(the QoS of each kind of topic is in :mod:`facecap_common.qos`)."""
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
BLENDSHAPES = "blendshapes"
FACE_JOINT_COMMANDS = "face_joint_commands"
DIAGNOSTICS = "/diagnostics"
# Ground truth published / recorded by the synthetic rig (same layouts as the measured topics).
GT_MARKERS_2D = "ground_truth/markers_2d"
GT_MARKERS_3D = "ground_truth/markers_3d"
GT_HEAD_POSE = "ground_truth/head_pose"

CAMERA_FRAME = "facecap_camera_optical"
HEAD_FRAME = "facecap_head"
