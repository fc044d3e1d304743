"""VMC protocol (Virtual Motion Capture, OSC over UDP) packets: blendshapes and the head.

One frame is, in this order (VMC protocol, "Performer -> Marionette" messages):

- ``/VMC/Ext/OK`` (int loaded=1, int calibration state=3 "calibrated", int calibration mode=0
  "normal", int tracking status: 1 when the head pose is fresh, else 0)
- ``/VMC/Ext/T`` (float time, seconds: the frame's stamp since the sender started)
- ``/VMC/Ext/Bone/Pos`` ("Head", float px, py, pz, float qx, qy, qz, qw) when a head pose is known
- ``/VMC/Ext/Blend/Val`` (string name, float value) for every shape
- ``/VMC/Ext/Blend/Apply`` () last, so the receiver applies the frame's shapes at once,

packed greedily into OSC bundles (time tag "immediately") of at most :data:`MAX_DATAGRAM_BYTES`
each, sent in order; the last one carries ``Apply``.

**Head pose conversion** (facecap head frame -> the receiver's Unity frame). Unity is
left-handed, Y up, and an avatar faces +Z with its right hand toward +X. The head frame
(``facecap_head``) has x toward the subject's left, y down and z backward (the face looks toward
-z). So Unity's (+X right, +Y up, +Z forward) is (-x, -y, -z) of the head frame: positions are
negated, ``p_unity = -p_head``. That point reflection is the change of handedness; as a change of
basis M = -I it leaves every rotation matrix unchanged (M R M^-1 = R), so the quaternion
components (x, y, z, w) are sent as they are. E.g. the subject turning to their left is a
rotation about +y_head (down) by a negative angle; in Unity that is a rotation about +Y (up) by a
negative angle, which (Unity's rotations are clockwise looking along the axis) turns the
avatar's +Z toward -X, its left. The head position sent is the head's translation from its
first received pose (the neutral frame), in metres.

**Naming modes.** ``perfect_sync`` sends the 52 ARKit names as they are (VRM "perfect sync"
avatars carry one blend shape clip per ARKit shape). ``vrm0`` sends the 12 VRM 0 presets, each a
clipped linear combination of ARKit weights (:data:`VRM0_TABLE`); the blinks are split into
their common part and the remainders, ``Blink = min(L, R)``, ``Blink_L = L - Blink``,
``Blink_R = R - Blink``, so that a receiver adding Blink and Blink_L closes the left eye by L.
"""
from __future__ import annotations

import struct
from enum import Enum

import numpy as np
from pythonosc.osc_message_builder import OscMessageBuilder

from .arkit import ARKIT_NAMES, INDEX, N_SHAPES

VMC_PORT = 39539          # the default port of VMC receivers (Virtual Motion Capture, VSeeFace)
# Largest datagram: a 1500-byte Ethernet MTU less the IPv4 (20) and UDP (8) headers, so that no
# bundle is fragmented on the way.
MAX_DATAGRAM_BYTES = 1472
HEAD_BONE = "Head"        # Unity HumanBodyBones name of the head

# /VMC/Ext/OK arguments (VMC protocol v2.5+): loaded, calibration state, calibration mode, and
# tracking status as the last one.
OK_LOADED = 1
OK_CALIBRATED = 3
OK_MODE_NORMAL = 0

ADDRESS_OK = "/VMC/Ext/OK"
ADDRESS_TIME = "/VMC/Ext/T"
ADDRESS_BONE = "/VMC/Ext/Bone/Pos"
ADDRESS_BLEND_VAL = "/VMC/Ext/Blend/Val"
ADDRESS_BLEND_APPLY = "/VMC/Ext/Blend/Apply"

_BUNDLE_HEADER = b"#bundle\x00" + struct.pack(">Q", 1)   # OSC time tag 1 = "immediately"
_SIZE = struct.Struct(">i")
_FLOAT = struct.Struct(">f")


class Naming(str, Enum):
    """Which blend shape names are sent."""

    VRM0 = "vrm0"                  #: the 12 VRM 0 presets, mapped by VRM0_TABLE
    PERFECT_SYNC = "perfect_sync"  #: the 52 ARKit names


VRM0_PRESETS = ("A", "I", "U", "E", "O", "Blink", "Blink_L", "Blink_R",
                "Joy", "Angry", "Sorrow", "Fun")

#: VRM 0 preset = clip(sum of coefficient * ARKit weight, 0, 1). The vowels follow the lip
#: shapes (A: open jaw, not rounded; I: spread lips; U: pucker; E: lowered lower lip; O: funnel);
#: the emotions the shapes that carry them (Fun: smile; Joy: a smile that squints the cheeks;
#: Angry: lowered brows and a sneer; Sorrow: frown and raised inner brows). The blinks are not in
#: the table: see the module docstring.
VRM0_TABLE: dict[str, dict[str, float]] = {
    "A": {"jawOpen": 1.0, "mouthFunnel": -0.5, "mouthPucker": -0.5, "mouthClose": -1.0},
    "I": {"mouthStretchLeft": 0.5, "mouthStretchRight": 0.5,
          "mouthSmileLeft": 0.2, "mouthSmileRight": 0.2},
    "U": {"mouthPucker": 1.0},
    "E": {"mouthLowerDownLeft": 0.5, "mouthLowerDownRight": 0.5},
    "O": {"mouthFunnel": 1.0},
    "Joy": {"cheekSquintLeft": 0.5, "cheekSquintRight": 0.5},
    "Angry": {"browDownLeft": 0.4, "browDownRight": 0.4,
              "noseSneerLeft": 0.1, "noseSneerRight": 0.1},
    "Sorrow": {"mouthFrownLeft": 0.4, "mouthFrownRight": 0.4, "browInnerUp": 0.2},
    "Fun": {"mouthSmileLeft": 0.5, "mouthSmileRight": 0.5},
}
_BLINKS = ("Blink", "Blink_L", "Blink_R")


def _vrm0_matrix() -> np.ndarray:
    M = np.zeros((len(VRM0_PRESETS), N_SHAPES))
    for i, preset in enumerate(VRM0_PRESETS):
        for name, c in VRM0_TABLE.get(preset, {}).items():
            M[i, INDEX[name]] = c
    return M


VRM0_MATRIX = _vrm0_matrix()   # (12, 52)
_BLINK_ROWS = [VRM0_PRESETS.index(b) for b in _BLINKS]
_EYE_BLINK = (INDEX["eyeBlinkLeft"], INDEX["eyeBlinkRight"])


def vrm0_weights(arkit: np.ndarray) -> np.ndarray:
    """(12,) VRM 0 preset weights in :data:`VRM0_PRESETS` order of (52,) ARKit weights."""
    w = np.clip(np.asarray(arkit, float), 0.0, 1.0)
    out = np.clip(VRM0_MATRIX @ w, 0.0, 1.0)
    left, right = w[_EYE_BLINK[0]], w[_EYE_BLINK[1]]
    both = min(left, right)
    out[_BLINK_ROWS] = (both, left - both, right - both)
    return out


def head_to_unity(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position (3,), quaternion (x, y, z, w)) in Unity's frame of a head rotation R (3, 3) and
    translation t (3,) (metres) given in facecap's head-frame axes (see the module docstring)."""
    from scipy.spatial.transform import Rotation
    return -np.asarray(t, float), Rotation.from_matrix(np.asarray(R, float)).as_quat()


def _message(address: str, *args) -> bytes:
    m = OscMessageBuilder(address=address)
    for a in args:
        if isinstance(a, float):
            m.add_arg(a, OscMessageBuilder.ARG_TYPE_FLOAT)
        else:
            m.add_arg(a)
    return m.build().dgram


class VmcEncoder:
    """Encodes one frame into OSC bundles (bytes, each at most :data:`MAX_DATAGRAM_BYTES`).

    The ``/VMC/Ext/Blend/Val`` messages of each name are built once by python-osc (with a
    placeholder value); per frame only their trailing big-endian float is replaced.
    """

    def __init__(self, naming: Naming | str = Naming.PERFECT_SYNC,
                 max_datagram: int = MAX_DATAGRAM_BYTES):
        self.naming = Naming(naming)
        self.names = ARKIT_NAMES if self.naming is Naming.PERFECT_SYNC else VRM0_PRESETS
        self.max_datagram = max_datagram
        self._val_templates = [bytearray(_message(ADDRESS_BLEND_VAL, n, 0.0)) for n in self.names]
        self._apply = _message(ADDRESS_BLEND_APPLY)
        longest = max(len(t) for t in self._val_templates) + _SIZE.size
        if len(_BUNDLE_HEADER) + longest + _SIZE.size + len(self._apply) > max_datagram:
            raise ValueError(f"max_datagram {max_datagram} is too small for one message")

    def values(self, arkit: np.ndarray) -> np.ndarray:
        """The values sent for (52,) ARKit weights, in :attr:`names` order."""
        if self.naming is Naming.PERFECT_SYNC:
            return np.clip(np.asarray(arkit, float), 0.0, 1.0)
        return vrm0_weights(arkit)

    def encode(self, arkit: np.ndarray, time_s: float, head=None,
               tracking: bool = True) -> list[bytes]:
        """The datagrams of one frame: (52,) ARKit weights, the time (s), ``head`` = (position
        (3,), quaternion (4,)) in Unity's frame (:func:`head_to_unity`) or None."""
        messages = [_message(ADDRESS_OK, OK_LOADED, OK_CALIBRATED, OK_MODE_NORMAL,
                             int(bool(tracking))),
                    _message(ADDRESS_TIME, float(time_s))]
        if head is not None:
            p, q = head
            messages.append(_message(ADDRESS_BONE, HEAD_BONE, *(float(v) for v in p),
                                     *(float(v) for v in q)))
        for template, v in zip(self._val_templates, self.values(arkit)):
            _FLOAT.pack_into(template, len(template) - _FLOAT.size, float(v))
            messages.append(bytes(template))
        messages.append(self._apply)
        return self._bundles(messages)

    def _bundles(self, messages: list[bytes]) -> list[bytes]:
        out, parts, size = [], [_BUNDLE_HEADER], len(_BUNDLE_HEADER)
        for m in messages:
            need = _SIZE.size + len(m)
            if size + need > self.max_datagram:
                out.append(b"".join(parts))
                parts, size = [_BUNDLE_HEADER], len(_BUNDLE_HEADER)
            parts += [_SIZE.pack(len(m)), m]
            size += need
        out.append(b"".join(parts))
        return out
