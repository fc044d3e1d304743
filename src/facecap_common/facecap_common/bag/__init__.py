"""ROS 2 MCAP bags that ``ros2 bag`` (Jazzy), rosbags, Foxglove and Rerun all read.

The layout is rosbag2's own (``rosbag2_storage_mcap``): header profile ``ros2``; one schema per
message type named ``pkg/msg/Type`` with encoding ``ros2msg`` and the complete ``.msg`` text
(:mod:`.schema`); one channel per topic with message encoding ``cdr`` and the channel metadata
``offered_qos_profiles`` (:mod:`.qos`) and ``topic_type_hash``; chunked, compressed, indexed, with a
Statistics record. Messages are serialised with ``rclpy.serialization`` (not ``mcap_ros2``, which
rejects numpy fixed-size array fields, see docs/PLATFORM.md).

    with BagWriter("capture.mcap") as bag:
        bag.write("/facecap/head_pose", pose, log_time_ns=t)
    for topic, msg, log_time_ns, publish_time_ns in BagReader("capture.mcap").messages():
        ...
"""
from .qos import DEFAULT_QOS, qos_from_yaml, qos_to_yaml
from .reader import BagAttachment, BagMessage, BagReader, RawBagMessage
from .schema import message_definition, type_name_of
from .writer import BagWriter, Compression

__all__ = ["BagWriter", "BagReader", "BagAttachment", "BagMessage", "RawBagMessage",
           "Compression", "DEFAULT_QOS", "qos_to_yaml", "qos_from_yaml", "message_definition",
           "type_name_of"]
