"""QoS profiles of facecap's topics (what each kind of topic offers and requests)."""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Images: reliable with a short queue. With the shipped Fast DDS profile (large shared-memory
# segments) reliable delivery of 720x480 and 1080p frames costs a few ms; see docs/transport.md.
IMAGE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Small per-frame topics: reliable, short history.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
# Per-frame stage data that may come in bursts: the reconstructor hands over the frames it kept
# for the first plane estimate at once (first_plane_frames, 30 by default, a second's worth), a
# stage catching up on its queue publishes back to back. A reliable writer keeping fewer than a
# burst overwrites samples a slower reader has not acknowledged yet: they are lost for it.
# Readers need the depth (DDS does not tell a subscriber a publisher's depth, so a recorder
# cannot adapt to it): 200 frames are ~7 s at 30 Hz; these messages are small (<= 100 kB).
BURST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Per-session constants (camera_info, mirror planes): latched for late joiners.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
