"""``std_msgs/Header`` from integer nanoseconds, and back."""
from builtin_interfaces.msg import Time
from std_msgs.msg import Header


def header(stamp_ns: int, frame_id: str) -> Header:
    h = Header()
    h.stamp = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    h.frame_id = frame_id
    return h


def stamp_ns(h: Header) -> int:
    return int(h.stamp.sec) * 1_000_000_000 + int(h.stamp.nanosec)
