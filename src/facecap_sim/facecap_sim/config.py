"""Configuration of the synthetic rig: geometry, motion and artefacts, with documented defaults.

All lengths in millimetres, angles in degrees, in the camera optical frame (x right, y down,
z forward) unless a name says otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace


# Saturated dot colours (BGR 0..255) the markers cycle through, as on a real subject whose dots
# repeat a few colours over the face; the ruler's three dots take the first three.
DEFAULT_PALETTE_BGR = ((30, 30, 220), (40, 190, 30), (220, 70, 30), (20, 210, 230),
                       (200, 40, 200))


@dataclass(frozen=True)
class RigConfig:
    """Camera, head placement, mirrors, markers and ruler (paper sections 3.1 and 4, fig. 2).

    The geometry as a parameter set; :data:`RIG_PRESETS` holds tuned, named sets. In the camera
    optical frame: the head sits ``head_origin_mm[2]`` in front of the camera (the head
    distance); each mirror is a vertical plane at ``mirror_angle_deg`` to the optical axis,
    ``mirror_offset_mm`` beside it at the pivot depth ``head z + mirror_depth_mm`` (the mirror
    distance), so the virtual camera (the camera reflected in the mirror, paper fig. 4) sees the
    face from the side; markers are discs of ``marker_radius_mm`` in the colours of
    ``marker_palette_bgr``.
    """

    name: str = "triple24"                # the preset the set comes from (ground_truth rig_name)
    width: int = 720                      # image size (pixels)
    height: int = 480
    focal_px: float = 800.0               # focal length, fx = fy (pixels)
    cx: float = 359.5
    cy: float = 239.5
    # plumb_bob k1 k2 p1 p2 k3 used when distortion is switched on (`--distortion`)
    distortion: tuple = (-0.12, 0.05, 0.0006, -0.0004, 0.0)
    head_origin_mm: tuple = (0.0, -12.0, 580.0)   # ear-marker centroid at frame 0 (camera
                                                  # frame); z is the head distance
    # Mirrors: planes parallel to the camera's y axis, one each side, beside the cheeks.
    # Chosen numerically so that each virtual camera sees the face ~62 deg from frontal, the
    # face's mirror image fits the glass and the glass clears the ears in the front view.
    mirror_angle_deg: float = 24.0        # angle between each mirror plane and the optical axis
    mirror_offset_mm: float = 104.0       # |x| of the mirror plane at the pivot depth ...
    mirror_depth_mm: float = -20.0        # ... head_origin z + this (just in front of the ears)
    mirror_front_mm: float = 170.0        # rectangle extent toward the camera from that point
    mirror_back_mm: float = 25.0          # rectangle extent away from the camera
    mirror_half_height_mm: float = 130.0  # half height of the rectangle (along y)
    # Reference ruler: a rigid bar fixed in the world in front of / below the chin (paper 4.1),
    # carrying three dots ruler_spacing_mm apart along the bar.
    ruler_spacing_mm: float = 40.0
    ruler_centre_mm: tuple = (0.0, 112.0, 505.0)
    ruler_tilt_deg: float = 10.0          # plate normal tilted up toward the camera
    ruler_yaw_deg: float = 0.0            # bar turned about the vertical axis (0: along x)
    ruler_plate_half_mm: tuple = (58.0, 7.0)  # half length and half height of the bar
    # False: flat printed dots on the bar's face; True: beads (spheres) on a thin rod, seen
    # from any side (a side view sees a flat dot on a frontal bar edge-on)
    ruler_beads: bool = False
    marker_radius_mm: float = 1.5         # marker size: dots of ~3 mm diameter (paper section 6)
    # True: 6 more rigid dots on a headband ~80 mm above the ear line (forehead and temples,
    # facecap_sim.head.HEADBAND_*), listed with the ear markers in the session's
    # head.rigid_markers: lever arms for the head pose (docs/sim-rigs.md). The head frame origin
    # is then the centroid of all 10 rigid dots; the head sits where it does without them.
    headband: bool = False
    marker_palette_bgr: tuple = DEFAULT_PALETTE_BGR   # dot colours, cycled over the markers
    skin_tolerance_mm: float = 6.0        # a marker within this of the skin along a ray shows
    min_facing_cos: float = 0.12          # a disc seen more obliquely than this is not visible
    click_sigma_px: float = 0.7           # user click error of the initial positions (session)


#: Named rig geometries (``facecap sim --rig NAME``), independent of the capture presets.
#: Viewing angle = angle between the face's frontal direction and the direction to a mirror's
#: virtual camera, at frame 0 (``bench``-free check: tests/test_rig_presets.py).
RIG_PRESETS = {
    # today's triple mirror: panels at 24 deg, virtual cameras ~62 deg off frontal; the mirror
    # views see the cheeks three-quarter on
    "triple24": RigConfig(),
    # near-profile mirrors: panels at 40 deg, further out and forward, virtual cameras ~90 deg
    # off frontal, so each mirror sees its cheek and ear from the side (edge-on for the lips).
    # A flat frontal ruler would be edge-on there: the ruler is a rod of beads turned 35 deg.
    # Tuned numerically (see docs/sim-rigs.md).
    "profile90": RigConfig(
        name="profile90", mirror_angle_deg=40.0, mirror_offset_mm=150.0, mirror_depth_mm=-60.0,
        mirror_front_mm=140.0, mirror_back_mm=90.0, mirror_half_height_mm=130.0,
        ruler_yaw_deg=35.0, ruler_plate_half_mm=(52.0, 1.0), ruler_beads=True),
}
DEFAULT_RIG = "triple24"


@dataclass(frozen=True)
class MotionConfig:
    """Speech-like facial motion and slow rigid head motion (the content the tracker must follow)."""

    fps: float = 30.0
    ramp_s: float = 0.6                   # motion ramps in smoothly from the neutral frame 0
    jaw_open_mm: float = 10.0             # chin displacement at full jaw opening
    lip_round_mm: float = 6.0             # lip displacement at full rounding
    smile_mm: float = 7.0                 # mouth-corner displacement at a full smile
    brow_raise_mm: float = 6.0            # brow displacement at a full raise
    syllable_hz: tuple = (3.0, 6.0)       # jaw opening rate range (speech syllables)
    yaw_deg: float = 8.0                  # rigid head motion amplitudes
    pitch_deg: float = 5.0
    translation_mm: float = 10.0
    head_hz: float = 0.25                 # typical rate of the rigid head motion
    facial: bool = True                   # switch the facial motion off (rigid only)
    rigid: bool = True                    # switch the rigid head motion off


@dataclass(frozen=True)
class ArtefactConfig:
    """Camera artefacts, each switchable (all on by default for the demo)."""

    noise: bool = True
    noise_sigma_dn: float = 2.5           # Gaussian sensor noise (digital numbers, 8-bit)
    interlace: bool = True                # odd rows exposed half a frame period later
    jpeg: bool = True
    jpeg_quality: int = 85
    glare: bool = True
    glare_radius_px: float = 9.0          # saturated core radius of the specular highlight
    occlusion: bool = True                # a finger passes in front of the lips
    occlusion_start_s: float = 1.5
    occlusion_frames: int = 8

    def clean(self) -> "ArtefactConfig":
        """The same configuration with every artefact switched off."""
        return replace(self, noise=False, interlace=False, jpeg=False, glare=False,
                       occlusion=False)


@dataclass(frozen=True)
class SimConfig:
    """Everything one simulated capture depends on (with ``seed``, it fixes every output byte)."""

    frames: int = 150
    seed: int = 0
    distortion: bool = False
    rig: RigConfig = field(default_factory=lambda: RIG_PRESETS[DEFAULT_RIG])
    motion: MotionConfig = field(default_factory=MotionConfig)
    artefacts: ArtefactConfig = field(default_factory=ArtefactConfig)
    bag_jpeg_quality: int = 85            # JPEG quality of the bag's CompressedImage frames


#: Capture presets (``facecap sim --preset NAME``): length and artefacts of a capture, on the
#: default rig; ``--rig`` chooses the geometry independently.
PRESETS = {
    # demo: 5 s at 30 fps, every artefact on moderately
    "default": SimConfig(),
    # bags/sample.mcap (<= 8 MB with JPEG frames)
    "sample": SimConfig(frames=75, bag_jpeg_quality=80,
                        artefacts=ArtefactConfig(occlusion_start_s=1.0)),
}
