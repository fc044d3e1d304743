"""The synthetic mirror rig behind ``facecap sim``: the test bed for tracker and reconstruction.

One pinhole camera, two planar mirrors beside the cheeks, a generic head carrying the paper's
marker set (section 3.1), speech-like facial motion plus rigid head motion, a vectorised
ray-casting renderer whose mirror views are physically reflected rays (section 4, fig. 4-5), and
switchable camera artefacts. Units in the core are millimetres in the camera optical frame
(x right, y down, z forward); files facing ROS are in metres.

Modules, one concept each:
    config     RigConfig / MotionConfig / ArtefactConfig, the rig presets (RIG_PRESETS:
               triple24, profile90; docs/sim-rigs.md) and the capture presets
    head       generic head (ellipsoids) and its marker set
    mirrors    planar mirror geometry and the Householder reflection (paper eq. 12)
    rig        the assembled rig: camera, mirrors, ruler, view regions
    motion     facial displacement bases, speech-like weights, rigid head motion
    raycast    ray / ellipsoid / disc / rectangle intersection, shared by renderer and truth
    render     the per-frame image
    truth      per-frame ground truth (3D, pose, 2D per view, visibility)
    artefacts  noise, interlace, JPEG, glare, occluder
    capture    orchestration and the output files (video, session, truth, CSV)
    selftest   rendered dot centroids vs the projected truth (facecap sim --self-test)
(The MCAP bag sink, which needs ROS messages, is facecap_bringup.sim_bag.)
"""
