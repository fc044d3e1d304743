"""Live Link Face packets: the UDP datagrams Epic's iPhone app sends to Unreal Engine (port 11111).

The layout (packet version 6), all multi-byte fields big-endian (network byte order: Unreal
serialises it with ``FNboSerializeToBuffer``):

======  =================  ===========================================================
offset  type               field
======  =================  ===========================================================
0       uint8              packet version (6)
1       int32 + bytes      device id: byte length L1, then L1 bytes UTF-8 (no terminator)
5+L1    int32 + bytes      subject name: byte length L2, then L2 bytes UTF-8
9+L1+L2 int32              frame time: frame number
13+...  float32            frame time: sub-frame (fraction of a frame, 0 <= s < 1)
17+...  int32              frame rate numerator (e.g. 60)
21+...  int32              frame rate denominator (e.g. 1)
25+...  uint8              value count (61 = ``EARFaceBlendShape::MAX``)
26+...  61 x float32       the 52 blendshapes in ``EARFaceBlendShape`` order, then HeadYaw,
                           HeadPitch, HeadRoll, LeftEyeYaw, LeftEyePitch, LeftEyeRoll,
                           RightEyeYaw, RightEyePitch, RightEyeRoll
======  =================  ===========================================================

so a packet is ``L1 + L2 + 270`` bytes. Sources: the open-source decoders
``aelzeiny/Animoji`` ``livelink.py`` (``parse('B')`` version, ``parse_str`` = ``>i`` length +
bytes for the device id and the subject, ``parse_frametime`` = ``>ifii``, ``parse('B')`` count,
61 ``>f4``) and ``JimWest/PyLiveLinkFace`` (``'!B61f'`` count and values; it writes the
version as a little-endian uint32 followed by "$" + the uuid, which is the same bytes as a
uint8 version followed by a big-endian int32 length 36 = 0x24 = "$" for a 36-character uuid).

Frame time: the app stamps frames with its timecode, frames since midnight at the frame rate.
:func:`frame_time` does the same from a message stamp (UTC midnight): frame number = whole
frames, sub-frame = the fraction left. The head angles are radians with Unreal's ``FRotator``
signs (yaw > 0: the subject turns to their right; pitch > 0: looks up; roll > 0: tilts toward
the right shoulder), from :func:`~facecap_animator.head_angles.head_ypr` (whose yaw and pitch
signs are REP 103's, the opposite). facecap sees no eyes: the eye angles are 0.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from .arkit import N_SHAPES, N_UNREAL_VALUES, UNREAL_INDEX

LIVELINK_PORT = 11111      # the port Unreal's Live Link Face source listens on
PACKET_VERSION = 6         # BLEND_SHAPE_PACKET_VER of the app that sends 61 values
NS_PER_DAY = 86_400 * 1_000_000_000
HEAD_SLOT = N_SHAPES       # HeadYaw, HeadPitch, HeadRoll at 52, 53, 54
# REP 103 (yaw left, pitch down, roll right) -> Unreal FRotator (yaw right, pitch up, roll right)
UNREAL_YPR_SIGNS = np.array([-1.0, -1.0, 1.0])

_LEN = struct.Struct(">i")
_FRAME_TIME = struct.Struct(">ifii")
_COUNT = struct.Struct(">B")
_VALUES = struct.Struct(f">{N_UNREAL_VALUES}f")


@dataclass(frozen=True)
class FrameTime:
    """Unreal's ``FQualifiedFrameTime``: frame number, sub-frame and the frame rate."""

    frame: int
    sub_frame: float
    rate_numerator: int
    rate_denominator: int = 1


def frame_time(stamp_ns: int, rate_numerator: int, rate_denominator: int = 1) -> FrameTime:
    """The timecode-like frame time of a stamp (ns since the epoch): frames since UTC midnight."""
    ns = int(stamp_ns) % NS_PER_DAY
    frames = ns * rate_numerator / (rate_denominator * 1e9)
    whole = int(frames)
    return FrameTime(whole, float(frames - whole), int(rate_numerator), int(rate_denominator))


def values_61(arkit: np.ndarray, head_ypr=None) -> np.ndarray:
    """(61,) packet values: (52,) ARKit weights (Apple's order) put in Unreal's order, then the
    head yaw/pitch/roll (REP 103, radians, converted to Unreal's signs) and six eye angles 0."""
    out = np.zeros(N_UNREAL_VALUES)
    out[UNREAL_INDEX] = np.asarray(arkit, float)
    if head_ypr is not None:
        out[HEAD_SLOT:HEAD_SLOT + 3] = UNREAL_YPR_SIGNS * np.asarray(head_ypr, float)
    return out


def _string(text: str) -> bytes:
    data = text.encode("utf-8")
    return _LEN.pack(len(data)) + data


class LiveLinkEncoder:
    """Encodes frames into Live Link Face packets for one device id and subject name."""

    def __init__(self, subject: str, device_id: str):
        self._prefix = bytes([PACKET_VERSION]) + _string(device_id) + _string(subject)

    def encode(self, values: np.ndarray, t: FrameTime) -> bytes:
        """One packet of (61,) :func:`values_61` at frame time ``t``."""
        return b"".join((self._prefix,
                         _FRAME_TIME.pack(t.frame, t.sub_frame, t.rate_numerator,
                                          t.rate_denominator),
                         _COUNT.pack(N_UNREAL_VALUES),
                         _VALUES.pack(*np.asarray(values, float))))
