# facecap session of sample.mcap, written by `facecap sim` (rig triple24, seed 0)
# the bag carries the same session (attachment session.yaml)
facecap_session: 1
name: sim-seed0
camera:
  width: 720
  height: 480
  fx: 800.0
  fy: 800.0
  cx: 359.5
  cy: 239.5
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  frame_id: facecap_camera_optical
views:
  front:
    polygon:
    - [228.0, 0.0]
    - [491.0, 0.0]
    - [491.0, 479.0]
    - [228.0, 479.0]
  mirror_left:
    polygon:
    - [23.5, 0.0]
    - [102.5, 0.0]
    - [202.4, 39.0]
    - [227.6, 48.9]
    - [227.6, 397.0]
    - [174.4, 414.1]
    - [23.5, 462.8]
  mirror_right:
    polygon:
    - [616.5, 0.0]
    - [695.5, 0.0]
    - [695.5, 462.8]
    - [544.6, 414.1]
    - [491.4, 397.0]
    - [491.4, 48.9]
    - [516.6, 39.0]
markers:
- name: lip_contour_00
  region: upper_lip
  colour: '#dc1e1e'
  initial:
    front: [330.5, 286.6]
    mirror_left: [61.0, 277.6]
- name: lip_contour_01
  region: upper_lip
  colour: '#1ebe28'
  initial:
    front: [348.2, 281.5]
    mirror_left: [49.6, 274.0]
    mirror_right: [676.3, 272.4]
- name: lip_contour_02
  region: upper_lip
  colour: '#1e46dc'
  initial:
    front: [371.3, 282.1]
    mirror_left: [43.2, 274.3]
    mirror_right: [668.6, 274.3]
- name: lip_contour_03
  region: upper_lip
  colour: '#e6d214'
  initial:
    front: [389.5, 285.4]
    mirror_right: [658.3, 278.3]
- name: lip_contour_04
  region: upper_lip
  colour: '#c828c8'
  initial:
    front: [315.0, 298.1]
    mirror_left: [75.1, 291.2]
- name: lip_contour_05
  region: upper_lip
  colour: '#dc1e1e'
  initial:
    front: [403.1, 299.2]
    mirror_right: [643.8, 289.9]
- name: lip_contour_06
  region: lower_lip
  colour: '#1ebe28'
  initial:
    front: [329.5, 314.2]
    mirror_left: [66.8, 303.9]
- name: lip_contour_07
  region: lower_lip
  colour: '#1e46dc'
  initial:
    front: [346.8, 320.1]
    mirror_left: [56.8, 307.0]
    mirror_right: [669.9, 305.1]
- name: lip_contour_08
  region: lower_lip
  colour: '#e6d214'
  initial:
    front: [371.4, 319.5]
    mirror_left: [48.2, 305.0]
    mirror_right: [662.9, 306.0]
- name: lip_contour_09
  region: lower_lip
  colour: '#c828c8'
  initial:
    front: [388.0, 313.0]
    mirror_right: [652.9, 303.7]
- name: lip_surface_00
  region: upper_lip
  colour: '#dc1e1e'
  initial:
    front: [325.0, 294.0]
    mirror_left: [65.1, 286.0]
- name: lip_surface_01
  region: upper_lip
  colour: '#1ebe28'
  initial:
    front: [341.1, 291.9]
    mirror_left: [55.0, 283.7]
- name: lip_surface_02
  region: upper_lip
  colour: '#1e46dc'
  initial:
    front: [352.9, 290.5]
    mirror_left: [48.9, 281.9]
    mirror_right: [676.5, 283.2]
- name: lip_surface_03
  region: upper_lip
  colour: '#e6d214'
  initial:
    front: [366.1, 290.1]
    mirror_left: [44.0, 281.3]
    mirror_right: [671.4, 282.8]
- name: lip_surface_04
  region: upper_lip
  colour: '#c828c8'
  initial:
    front: [377.8, 292.4]
    mirror_right: [663.8, 284.3]
- name: lip_surface_05
  region: upper_lip
  colour: '#dc1e1e'
  initial:
    front: [395.1, 293.9]
    mirror_right: [655.0, 286.1]
- name: lip_surface_06
  region: lower_lip
  colour: '#1ebe28'
  initial:
    front: [325.5, 304.9]
    mirror_left: [65.6, 296.2]
- name: lip_surface_07
  region: lower_lip
  colour: '#1e46dc'
  initial:
    front: [339.1, 307.9]
    mirror_left: [56.8, 296.5]
- name: lip_surface_08
  region: lower_lip
  colour: '#e6d214'
  initial:
    front: [353.6, 308.2]
    mirror_left: [49.4, 296.0]
    mirror_right: [673.9, 297.5]
- name: lip_surface_09
  region: lower_lip
  colour: '#c828c8'
  initial:
    front: [366.9, 308.6]
    mirror_left: [45.8, 297.6]
    mirror_right: [669.1, 297.4]
- name: lip_surface_10
  region: lower_lip
  colour: '#dc1e1e'
  initial:
    front: [379.5, 307.7]
    mirror_right: [662.0, 296.9]
- name: lip_surface_11
  region: lower_lip
  colour: '#1ebe28'
  initial:
    front: [394.4, 304.8]
    mirror_right: [653.5, 294.7]
- name: mouth_00
  region: upper_mouth
  colour: '#1e46dc'
  initial:
    front: [336.3, 272.1]
    mirror_left: [57.6, 267.2]
- name: mouth_01
  region: upper_mouth
  colour: '#e6d214'
  initial:
    front: [360.0, 271.8]
    mirror_left: [46.2, 265.6]
    mirror_right: [672.0, 267.9]
- name: mouth_02
  region: upper_mouth
  colour: '#c828c8'
  initial:
    front: [381.8, 271.6]
    mirror_right: [661.2, 267.2]
- name: mouth_03
  region: lower_mouth
  colour: '#dc1e1e'
  initial:
    front: [299.7, 290.2]
    mirror_left: [93.4, 283.8]
- name: mouth_04
  region: lower_mouth
  colour: '#1ebe28'
  initial:
    front: [418.4, 289.9]
    mirror_right: [625.1, 285.4]
- name: mouth_05
  region: lower_mouth
  colour: '#1e46dc'
  initial:
    front: [299.6, 312.0]
    mirror_left: [99.9, 303.6]
- name: mouth_06
  region: lower_mouth
  colour: '#e6d214'
  initial:
    front: [419.5, 311.3]
    mirror_right: [619.7, 304.2]
- name: mouth_07
  region: lower_mouth
  colour: '#c828c8'
  initial:
    front: [337.2, 331.5]
    mirror_left: [70.2, 317.8]
- name: mouth_08
  region: lower_mouth
  colour: '#dc1e1e'
  initial:
    front: [382.0, 331.4]
    mirror_right: [648.7, 317.2]
- name: mouth_09
  region: jaw
  colour: '#1ebe28'
  initial:
    front: [358.2, 338.9]
    mirror_left: [66.0, 322.5]
    mirror_right: [653.6, 322.1]
- name: cheek_00
  region: right_cheek
  colour: '#1e46dc'
  initial:
    front: [274.4, 236.3]
    mirror_left: [135.3, 237.5]
- name: cheek_01
  region: right_cheek
  colour: '#e6d214'
  initial:
    front: [295.4, 229.4]
    mirror_left: [97.4, 230.7]
- name: cheek_02
  region: left_cheek
  colour: '#c828c8'
  initial:
    front: [421.6, 229.0]
    mirror_right: [623.1, 230.4]
- name: cheek_03
  region: left_cheek
  colour: '#dc1e1e'
  initial:
    front: [444.5, 238.3]
    mirror_right: [585.0, 236.8]
- name: cheek_04
  region: right_cheek
  colour: '#1ebe28'
  initial:
    front: [275.4, 271.4]
    mirror_left: [157.1, 270.4]
- name: cheek_05
  region: right_cheek
  colour: '#1e46dc'
  initial:
    front: [289.1, 261.1]
    mirror_left: [118.1, 258.9]
- name: cheek_06
  region: left_cheek
  colour: '#e6d214'
  initial:
    front: [431.0, 261.3]
    mirror_right: [601.0, 259.0]
- name: cheek_07
  region: left_cheek
  colour: '#c828c8'
  initial:
    front: [444.5, 272.8]
    mirror_right: [561.1, 269.5]
- name: forehead_00
  region: forehead
  colour: '#dc1e1e'
  initial:
    front: [327.5, 113.3]
    mirror_left: [86.7, 130.3]
- name: forehead_01
  region: forehead
  colour: '#1ebe28'
  initial:
    front: [358.1, 108.5]
    mirror_left: [71.2, 129.8]
    mirror_right: [646.7, 129.5]
- name: forehead_02
  region: forehead
  colour: '#1e46dc'
  initial:
    front: [391.0, 112.1]
    mirror_right: [633.8, 130.8]
- name: forehead_03
  region: forehead
  colour: '#e6d214'
  initial:
    front: [306.1, 139.9]
    mirror_left: [95.0, 151.6]
- name: forehead_04
  region: forehead
  colour: '#c828c8'
  initial:
    front: [332.4, 133.1]
    mirror_left: [73.4, 148.0]
- name: forehead_05
  region: forehead
  colour: '#dc1e1e'
  initial:
    front: [359.1, 131.2]
    mirror_left: [61.1, 149.8]
    mirror_right: [657.7, 148.9]
- name: forehead_06
  region: forehead
  colour: '#1ebe28'
  initial:
    front: [386.8, 133.0]
    mirror_right: [643.8, 149.3]
- name: forehead_07
  region: forehead
  colour: '#1e46dc'
  initial:
    front: [412.9, 140.7]
    mirror_right: [624.4, 152.0]
- name: forehead_08
  region: right_eye
  colour: '#e6d214'
  initial:
    front: [310.1, 158.8]
    mirror_left: [83.0, 170.4]
- name: forehead_09
  region: left_eye
  colour: '#c828c8'
  initial:
    front: [406.4, 159.8]
    mirror_right: [636.3, 168.8]
- name: ear_l_upper
  region: ear
  colour: '#dc1e1e'
  initial:
    front: [470.9, 204.7]
    mirror_right: [500.3, 205.7]
- name: ear_l_lower
  region: ear
  colour: '#1ebe28'
  initial:
    front: [471.2, 241.7]
    mirror_right: [500.4, 240.5]
- name: ear_r_upper
  region: ear
  colour: '#1e46dc'
  initial:
    front: [248.0, 206.0]
    mirror_left: [218.8, 206.0]
- name: ear_r_lower
  region: ear
  colour: '#e6d214'
  initial:
    front: [248.1, 240.5]
    mirror_left: [218.3, 239.9]
- name: ruler_left
  region: ruler
  colour: '#dc1e1e'
  initial:
    front: [295.5, 417.7]
    mirror_left: [96.6, 396.3]
    mirror_right: [666.8, 382.2]
- name: ruler_centre
  region: ruler
  colour: '#1ebe28'
  initial:
    front: [359.9, 416.2]
    mirror_left: [72.6, 389.3]
    mirror_right: [645.3, 388.7]
- name: ruler_right
  region: ruler
  colour: '#1e46dc'
  initial:
    front: [423.4, 416.6]
    mirror_left: [53.7, 380.3]
    mirror_right: [622.5, 396.2]
head:
  rigid_markers: [ear_l_upper, ear_l_lower, ear_r_upper, ear_r_lower]
rulers:
- markers: [ruler_left, ruler_centre]
  length_mm: 40.0
- markers: [ruler_centre, ruler_right]
  length_mm: 40.0
- markers: [ruler_left, ruler_right]
  length_mm: 80.0
source: {uri: sample.mcap, rate: realtime, loop: false, start_frame: 0}
tracker: {interlace: 1}
reconstruction: {}
animation: {}
