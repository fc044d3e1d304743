# frame_source parameters for a live V4L2 camera (every key is a declared parameter; see the
# README's frame_source table). With a colcon build of ros_ws:
#   ros2 run facecap_tracker frame_source --ros-args --params-file config/frame_source.params.yaml
# or from the venv:
#   .venv/bin/frame_source --ros-args --params-file ros_ws/config/frame_source.params.yaml
/**:
  ros__parameters:
    session: ""                 # a session YAML gives camera_info and the default source
    source: /dev/video0         # or an index ("0"), a video file, an image folder, an .mcap bag
    width: 720                  # what the paper's DV camera delivered
    height: 480
    fps: 30.0
    fourcc: MJPG                # compressed transfer keeps USB 2 cameras at full rate
    rate: realtime              # a device is always paced by the device itself
    publish_compressed: true    # also publish image_raw/compressed for recording
    jpeg_quality: 90
    frame_id: facecap_camera_optical
