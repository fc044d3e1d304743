"""facecap_tracker: frame sources and adaptive Kalman marker tracking (paper section 3).

Pure core modules (no rclpy): :mod:`.sources`. ROS nodes: :mod:`.frame_source_node`.
"""
