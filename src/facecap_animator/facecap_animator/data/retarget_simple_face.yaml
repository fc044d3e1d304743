# Retargeting for a simple servo face: jaw, two brows, two lip corners, two eyelids, neck pan/tilt.
# Loaded by the face_joints node (parameter retarget_file); format: facecap_animator/retarget.py.
# Each joint: position = offset + sum(gain * input), clipped to limits, moving at most
# max_velocity per second. Inputs: the 52 ARKit weights (0..1) and head_yaw / head_pitch /
# head_roll (radians; yaw > 0 turns to the subject's left, pitch > 0 looks down, roll > 0 tilts
# toward the right shoulder). Joint units here are radians.
facecap_retarget: 1
joints:
  jaw:                        # opens downward: 0 closed, 0.45 rad fully open
    offset: 0.0
    limits: [0.0, 0.45]
    max_velocity: 6.0         # speech moves the jaw at 3-6 syllables per second
    inputs: {jawOpen: 0.45}
  brow_left:                  # > 0 raises the subject's left brow
    offset: 0.0
    limits: [-0.3, 0.4]
    max_velocity: 3.0
    inputs: {browInnerUp: 0.2, browOuterUpLeft: 0.2, browDownLeft: -0.3}
  brow_right:
    offset: 0.0
    limits: [-0.3, 0.4]
    max_velocity: 3.0
    inputs: {browInnerUp: 0.2, browOuterUpRight: 0.2, browDownRight: -0.3}
  lip_corner_left:            # > 0 pulls the corner up and out (smile), < 0 down (frown)
    offset: 0.0
    limits: [-0.35, 0.5]
    max_velocity: 4.0
    inputs: {mouthSmileLeft: 0.5, mouthFrownLeft: -0.35, mouthPucker: -0.15}
  lip_corner_right:
    offset: 0.0
    limits: [-0.35, 0.5]
    max_velocity: 4.0
    inputs: {mouthSmileRight: 0.5, mouthFrownRight: -0.35, mouthPucker: -0.15}
  eyelid_left:                # 0 open, 1.0 rad closed; a blink takes ~0.1 s
    offset: 0.0
    limits: [0.0, 1.0]
    max_velocity: 12.0
    inputs: {eyeBlinkLeft: 1.0, eyeSquintLeft: 0.3, eyeWideLeft: -0.2}
  eyelid_right:
    offset: 0.0
    limits: [0.0, 1.0]
    max_velocity: 12.0
    inputs: {eyeBlinkRight: 1.0, eyeSquintRight: 0.3, eyeWideRight: -0.2}
  neck_pan:                   # > 0 turns the robot to its left, following head_yaw
    offset: 0.0
    limits: [-1.2, 1.2]
    max_velocity: 2.0
    inputs: {head_yaw: 1.0}
  neck_tilt:                  # > 0 tilts the robot's head down, following head_pitch
    offset: 0.0
    limits: [-0.6, 0.6]
    max_velocity: 2.0
    inputs: {head_pitch: 1.0}
