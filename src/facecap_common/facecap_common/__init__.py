"""facecap shared infrastructure.

Pure modules (no rclpy): :mod:`.errors`, :mod:`.session`, :mod:`.camera`.
ROS adapters: :mod:`.wire` (the one owner of every topic's message layout),
:mod:`.topics` (names and QoS), :mod:`.node` (process entry points), :mod:`.bag` (MCAP I/O).
"""
