# facecap session file: everything the graph needs to know about one capture set-up.
# Load and validate with `facecap check-session FILE` (a malformed file is refused with one line
# naming the key and the problem). Paths are relative to this file.
facecap_session: 1            # format version (required)
name: example-rig             # free text, used in logs and recordings

camera:                       # intrinsics of the one physical camera (Zhang calibration, paper 4)
  camera_info: camera_info.yaml   # a ROS camera_info YAML (what `facecap calibrate` writes) ...
  # ... or inline instead of camera_info:
  # width: 720
  # height: 480
  # fx: 800.0
  # fy: 800.0
  # cx: 359.5
  # cy: 239.5
  # distortion: [0.0, 0.0, 0.0, 0.0, 0.0]   # plumb_bob k1 k2 p1 p2 k3
  frame_id: facecap_camera_optical

views:                        # image regions (polygons, pixels) of the front view and the mirrors
  front:        {polygon: [[240, 0], [480, 0], [480, 480], [240, 480]]}
  mirror_left:  {polygon: [[0, 0], [240, 0], [240, 480], [0, 480]]}     # mirror on the image left
  mirror_right: {polygon: [[480, 0], [720, 0], [720, 480], [480, 480]]}

markers:                      # every marker: name, face region, colour, first-frame positions
  - name: lip_contour_00
    region: upper_lip         # jaw, lower_mouth, lower_lip, upper_lip, upper_mouth, left_cheek,
                              # right_cheek, nose, left_eye, right_eye, forehead (paper fig. 8),
                              # or ear / ruler for markers that are not face feature points
    colour: "#d02020"         # RGB of the dot (tracker templates start from the first frame)
    initial:                  # pixel position in each view where it is visible in frame 0
      front: [352.0, 301.5]
      mirror_left: [171.2, 298.0]
  - name: ear_l_upper
    region: ear
    colour: "#20a040"
    initial: {front: [260.0, 230.0], mirror_left: [120.0, 231.0]}
  # ...

head:
  rigid_markers: [ear_l_upper, ear_l_lower, ear_r_upper, ear_r_lower]   # >= 3, paper 4.2

rulers:                       # reference ruler(s): two markers and their true distance (paper 4.1)
  - {markers: [ruler_left, ruler_centre], length_mm: 40.0}

source:                       # default frame source (overridable on the command line)
  uri: capture.mkv            # /dev/video0, 0, a video file, an image folder or an .mcap bag
  rate: realtime              # realtime | max | a number in Hz
  loop: false
  start_frame: 0

tracker:                      # paper section 3 (defaults shown)
  search_window_px: 15        # half-size of the search window around the prediction
  template_px: 7              # half-size of a marker's RGB template
  sigma_base_px: 0.5          # sigma_base: base measurement standard deviation (pixels)
  alpha: 4.0                  # weight of the correlation cost in the measurement variance
  velocity_sigma_px: 2.0      # sigma_v: process noise on velocity per frame (pixels)
  lost_cost: 0.6              # cost above which a measurement is treated as an occlusion

reconstruction: {}            # paper section 4 parameters (defaults)
animation: {}                 # paper section 5 parameters (defaults)
