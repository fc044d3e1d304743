# facecap session file: everything the graph needs to know about one capture set-up.
# `facecap check-session FILE` validates it; a malformed file is refused with one line naming
# the key and the problem. Relative paths are relative to this file. `facecap sim` writes a full
# one (57 markers) next to its capture; this example is complete but keeps only a few markers.
facecap_session: 1            # format version (required)
name: example-rig             # free text, used in logs and recordings

camera:                       # the one physical camera (Zhang calibration, paper section 4)
  # Either a ROS camera_info YAML (what `facecap calibrate` / camera_calibration write) ...
  #   camera_info: camera_info.yaml
  # ... or the intrinsics inline:
  width: 720
  height: 480
  fx: 800.0
  fy: 800.0
  cx: 359.5
  cy: 239.5
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]   # plumb_bob k1 k2 p1 p2 k3 (raw pixels are distorted;
  #                                         a fisheye lens or k4-k6 are refused: not modelled)
  frame_id: facecap_camera_optical

views:                        # image regions (polygons, pixels) of the front view and mirrors;
  front:                      # only data inside a view's polygon is used for that view (4.1)
    polygon: [[250, 0], [470, 0], [470, 480], [250, 480]]
  mirror_left:                # the mirror seen on the left of the image
    polygon: [[0, 40], [240, 40], [240, 460], [0, 460]]
  mirror_right:               # the mirror seen on the right of the image
    polygon: [[480, 40], [720, 40], [720, 460], [480, 460]]

markers:                      # every marker: name, region, colour, first-frame positions
  - name: lip_contour_00
    region: upper_lip         # one of the 11 face regions (paper fig. 8): jaw, lower_mouth,
                              # lower_lip, upper_lip, upper_mouth, left_cheek, right_cheek, nose,
                              # left_eye, right_eye, forehead; or ear / ruler (not feature points)
    colour: "#d02020"         # RGB of the dot, '#rrggbb' or [r, g, b]
    initial:                  # h_i(0): pixel position in each view where it is visible in
      front: [352.0, 301.5]   # frame 0 (paper 3.2 step 1; the user clicks these)
      mirror_left: [171.2, 298.0]
  - name: lip_contour_05
    region: lower_lip
    colour: "#2040d0"
    initial: {front: [361.0, 322.0], mirror_right: [560.4, 318.9]}
  - {name: ear_l_upper, region: ear, colour: "#20a040", initial: {front: [262.0, 228.0], mirror_left: [118.0, 226.0]}}
  - {name: ear_l_lower, region: ear, colour: "#d0c020", initial: {front: [265.0, 262.0], mirror_left: [121.0, 262.5]}}
  - {name: ear_r_upper, region: ear, colour: "#20a040", initial: {front: [457.0, 228.0], mirror_right: [601.0, 226.0]}}
  - {name: ear_r_lower, region: ear, colour: "#d0c020", initial: {front: [454.0, 262.0], mirror_right: [598.0, 262.5]}}
  - {name: ruler_left, region: ruler, colour: "#d020d0", initial: {front: [330.0, 420.0], mirror_left: [200.0, 418.0]}}
  - {name: ruler_centre, region: ruler, colour: "#20a040", initial: {front: [360.0, 421.0]}}

head:
  rigid_markers: [ear_l_upper, ear_l_lower, ear_r_upper, ear_r_lower]   # >= 3 (paper 4.2)

rulers:                       # reference rulers: two markers and their true distance (paper 4.1)
  - {markers: [ruler_left, ruler_centre], length_mm: 40.0}

source:                       # default frame source; frame_source parameters override it
  uri: capture.mkv            # /dev/video0, 0 (device index), a video file, an image folder,
                              # or an .mcap bag with /facecap/image_raw[/compressed]
  rate: realtime              # realtime | max | frames per second
  loop: false
  start_frame: 0

tracker:                      # adaptive Kalman tracking, paper section 3.2 (defaults shown;
                              # docs/tracking.md explains each step and its measurements)
  search_window_px: 15        # largest half-size of the search window (cap of the gate)
  template_px: 3              # half-size of a marker's RGB template (7x7: the dot and skin)
  sigma_base_px: 0.5          # sigma_base: base measurement standard deviation
  alpha: 4.0                  # weight of the correlation cost: sigma^2 = sigma_base^2 + alpha*Cost
  velocity_sigma_px: 2.0      # sigma_v: change of the velocity over one frame (px/frame, 1 sigma)
  lost_cost: 0.6              # cost (0 perfect, 1 unrelated, 2 inverted) above which a
                              # measurement is treated as an occlusion
  gate_sigmas: 3.0            # search window half-size in predicted position sigmas
  min_search_px: 2            # smallest half-size of the search window
  predicted_frames: 10        # frames a rejected marker is predicted before it is lost
  confirm_frames: 3           # a re-acquired marker is reported measured after this many
                              # measured frames in a row (tentative before; 0/1: at once)
  confirm_layout_px: 4.0      # ... and if its offsets to its layout neighbours moved by at
                              # most this since last confirmed (0: no check)
  epipolar_px: 2.0            # a marker measured in the front view and a mirror further than
                              # this from its epipolar line is withheld (predicted) in the
                              # view of the shorter run (0: no check)
  neighbours: 6               # nearest markers of the view a predicted marker moves with
  reacquire_px: 4.0           # search window cap of a predicted or lost marker
  reacquire_cost: 0.4         # cost below which a predicted or lost marker is re-acquired
  paired_lost_cost: 0.8       # lost_cost of a marker measured in the other view of a front/
                              # mirror pair (the epipolar check catches a wrong match there)
  paired_reacquire_cost: 0.5  # reacquire_cost of such a marker
  line_search_px: 4.0         # a marker not measured in a view but measured in the other
                              # view of a front/mirror pair is sought this far from its
                              # prediction along that pair's epipolar line (0: no line search)
  line_min_coverage: 0.5      # ... and reported measured where its dot covers this many px
  min_separation_px: 1.5      # two markers of a view never measure the same dot
  centroid_px: 2              # half-size of the centroid window (subpixel="centroid")
  snap_px: 4                  # the initial clicks are snapped to a dot within this radius
  adapt_cost: 0.3             # templates adapt only after matches better than this ...
  template_rate: 0.05         # ... by this fraction toward the current patch ...
  template_anchor: 0.01       # ... and this fraction back toward the initial template
  colour_weight: 0.5          # cost added to a candidate whose centre lacks the dot's colour
  distance_weight: 0.5        # motion prior: cost added at the gate's rim (0 at the prediction)
  ambiguity_margin: 0.1       # a runner-up dot scoring within this of the best: not measured
  max_deviation_px: 4.0       # a step may differ from its measured neighbours' mean by this
  twin_px: 16.0               # same-coloured markers this close in the layout keep their
                              # order: no match past the midpoint toward the twin; one
                              # re-acquired while its twin is missing waits for its
                              # epipolar pair (0: off)
  search_candidates: 32       # 0: eq. 3 at every candidate of the window; N: only at the N
                              # best by the colour and motion priors (faster, less accurate)
  interlace: 0                # 0 progressive; 1 interlaced, per frame (measurement moved back
                              # a quarter frame); 2 interlaced, the two fields tracked apart
  initialise: auto            # seeds: start at the markers' initial positions; register: find
                              # that layout in the first frame seen (a start mid-take); auto:
                              # seeds on the session's own frame, register otherwise
  kernel: auto                # the per-frame search: compiled (numba), numpy (the reference
                              # implementation), auto: compiled when numba is installed

reconstruction:               # paper sections 4.1-4.2 (defaults shown)
  plane_frames: 450           # the calibration window: frames the mirror planes come from
                              # (15 s at 30 fps: one frame's ruler fixes the scale to ~1 %)
  first_plane_frames: 30      # live: first planes from this many frames, again at 2x, 4x ...
                              # up to plane_frames (offline: the whole window at once)
  max_residual_px: 3.0        # reprojection residual above which a 3D point is dropped
  method: refined             # linear (the paper's eqs. 4-15) | refined (bundle adjustment)
  mirrors_file: ""            # a previous run's mirrors.yaml: reuse its planes (rig not moved)
  refine_intrinsics: false    # the bundle adjustment also refines fx, fy, cx, cy
  neutral_frame: 0            # frame whose face is neutral (origin of the head frame)
  head_frame_file: ""         # a previous run's head_frame.yaml: its head frame and neutral
                              # face (the same neutral for several takes; rig not moved)
  rigid_weights: false        # weight rigid markers by 1 / residual^2 in the head pose
  refine_reference: true      # average the rigid set's shape over the take (head pose)
  rigid_outlier_mm: 2.0       # leave out a rigid marker this far from that shape (0: never)
  rigid_reprojection: true    # refine the pose on the rigid markers' images in every view
                              # (those seen in one view too)
  images_pose: true           # fewer than three rigid markers reconstructed: the pose from
                              # their images alone (false: the last pose is held)

animation:                    # paper section 5 (defaults shown)
  rbf_scale_mm: 64.0          # r0 in phi(r) = exp(-r / r0), r in millimetres (eq. 17)
  blink_period_s: 2.5         # mean interval of the random eyelid blinks (0: never blink)
  blink_duration_s: 0.25      # one blink, closing and opening the lids
  blink_seed: 0               # seed of the random blink process
  blend_band_mm: 20.0         # width of the blend at region boundaries (along the mesh)
  missing_decay_s: 0.3        # a marker lost this frame eases from its last displacement to
                              # the one its region's other markers imply (time constant)
