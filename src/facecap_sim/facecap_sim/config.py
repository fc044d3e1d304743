"""Configuration of the synthetic rig: geometry, motion and artefacts, with documented defaults.

All lengths in millimetres, angles in degrees, in the camera optical frame (x right, y down,
z forward) unless a name says otherwise.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class RigConfig:
    """Camera, head placement, mirrors and ruler (paper sections 3.1 and 4, fig. 2)."""

    width: int = 720                      # image size (pixels)
    height: int = 480
    focal_px: float = 800.0               # fx = fy
    cx: float = 359.5
    cy: float = 239.5
    # plumb_bob k1 k2 p1 p2 k3 used when distortion is switched on (`--distortion`)
    distortion: tuple = (-0.12, 0.05, 0.0006, -0.0004, 0.0)
    head_origin_mm: tuple = (0.0, -12.0, 580.0)   # ear-marker centroid at frame 0 (camera frame)
    # Mirrors: planes parallel to the camera's y axis, one each side, beside the cheeks.
    # Chosen numerically so that each virtual camera sees the face ~62 deg from frontal, the
    # face's mirror image fits the glass and the glass clears the ears in the front view.
    mirror_angle_deg: float = 24.0        # angle between each mirror plane and the optical axis
    mirror_offset_mm: float = 104.0       # |x| of the mirror plane at the pivot depth ...
    mirror_depth_mm: float = -20.0        # ... head_origin z + this (just in front of the ears)
    mirror_front_mm: float = 170.0        # rectangle extent toward the camera from that point
    mirror_back_mm: float = 25.0          # rectangle extent away from the camera
    mirror_half_height_mm: float = 130.0  # half height of the rectangle (along y)
    # Reference ruler: a rigid bar fixed in the world in front of / below the chin (paper 4.1).
    ruler_spacing_mm: float = 40.0
    ruler_centre_mm: tuple = (0.0, 112.0, 505.0)
    ruler_tilt_deg: float = 10.0          # plate normal tilted up toward the camera
    marker_radius_mm: float = 1.5         # dots of ~3 mm diameter (paper section 6)
    skin_tolerance_mm: float = 6.0        # a marker within this of the skin along a ray shows
    min_facing_cos: float = 0.12          # a disc seen more obliquely than this is not visible
    click_sigma_px: float = 0.7           # user click error of the initial positions (session)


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
    rig: RigConfig = field(default_factory=RigConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    artefacts: ArtefactConfig = field(default_factory=ArtefactConfig)
    bag_jpeg_quality: int = 85            # JPEG quality of the bag's CompressedImage frames


PRESETS = {
    # demo: 5 s at 30 fps, every artefact on moderately
    "default": SimConfig(),
    # bags/sample.mcap (<= 8 MB with JPEG frames)
    "sample": SimConfig(frames=75, bag_jpeg_quality=80,
                        artefacts=ArtefactConfig(occlusion_start_s=1.0)),
}
