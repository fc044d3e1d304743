"""Apple ARKit's 52 face blendshapes: names, orders and which ones markers can observe.

:data:`ARKIT_NAMES` is the order of Apple's ``ARFaceAnchor.BlendShapeLocation`` documentation
(left eye, right eye, mouth and jaw, eyebrows, cheeks, nose, tongue), the names exactly as ARKit
spells them (``eyeBlinkLeft`` ... ``tongueOut``). facecap publishes weights in this order on
``/facecap/blendshapes`` and writes it as the columns of ``blendshapes.csv``.

:data:`UNREAL_ORDER` is Unreal Engine's ``EARFaceBlendShape`` enum (AppleARKitFaceSupport, the
order of the 61 values of a Live Link Face packet): the same 52 shapes, capitalised, followed by
the head and eye rotations. The two orders happen to coincide; :data:`UNREAL_INDEX` maps ours
onto Unreal's anyway, so a change on either side is one table here (the tests check the mapping).

"Left" and "Right" are the subject's own (anatomical) sides, as in the rig's head model: the
subject's left is +x of the head frame (the image right).
"""
from __future__ import annotations

import numpy as np

ARKIT_NAMES: tuple[str, ...] = (
    # left eye
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft",
    # right eye
    "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight",
    # mouth and jaw
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight",
    "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight",
    "mouthUpperUpLeft", "mouthUpperUpRight",
    # eyebrows
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    # cheeks
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight",
    # nose
    "noseSneerLeft", "noseSneerRight",
    # tongue
    "tongueOut",
)
N_SHAPES = len(ARKIT_NAMES)
INDEX = {name: i for i, name in enumerate(ARKIT_NAMES)}

#: Unreal's ``EARFaceBlendShape`` (values 0..60), the layout of a Live Link Face packet.
UNREAL_ORDER: tuple[str, ...] = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft",
    "EyeSquintLeft", "EyeWideLeft",
    "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight",
    "JawForward", "JawLeft", "JawRight", "JawOpen",
    "MouthClose", "MouthFunnel", "MouthPucker", "MouthLeft", "MouthRight",
    "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft", "MouthFrownRight",
    "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight",
    "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper",
    "MouthPressLeft", "MouthPressRight", "MouthLowerDownLeft", "MouthLowerDownRight",
    "MouthUpperUpLeft", "MouthUpperUpRight",
    "BrowDownLeft", "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight",
    "CheekPuff", "CheekSquintLeft", "CheekSquintRight",
    "NoseSneerLeft", "NoseSneerRight",
    "TongueOut",
    # "Treat the head rotation as curves for LiveLink support", then both eyes
    "HeadYaw", "HeadPitch", "HeadRoll",
    "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)
N_UNREAL_SHAPES = 52      # EARFaceBlendShape values before HeadYaw
N_UNREAL_VALUES = len(UNREAL_ORDER)   # 61 = EARFaceBlendShape::MAX

#: (52,) index into :data:`UNREAL_ORDER` of each of :data:`ARKIT_NAMES`.
UNREAL_INDEX = np.array([UNREAL_ORDER.index(n[0].upper() + n[1:]) for n in ARKIT_NAMES])

#: Shapes that face markers cannot observe: the eye gaze (no marker on the eyeball) and the
#: tongue. The solver keeps them at 0 unless another source provides them.
UNOBSERVABLE = tuple(n for n in ARKIT_NAMES if n.startswith("eyeLook")) + ("tongueOut",)
#: Shapes whose weight may come from another source than the markers (the animator's eyelids).
BLINK_NAMES = ("eyeBlinkLeft", "eyeBlinkRight")


def weights_by_name(weights: np.ndarray) -> dict[str, float]:
    """{ARKit name: weight} of a (52,) weight vector in :data:`ARKIT_NAMES` order."""
    return {n: float(w) for n, w in zip(ARKIT_NAMES, weights)}


class ArkitVector:
    """Maps the names of incoming weights onto :data:`ARKIT_NAMES` order (cached per name list).

    ``vector(names, weights)`` is (52,), 0 for the shapes not given; :attr:`unknown` the names
    seen that are not ARKit shapes (ignored).
    """

    def __init__(self):
        self._names: tuple | None = None
        self._src = self._dst = np.zeros(0, int)
        self.unknown: tuple = ()

    def vector(self, names, weights) -> np.ndarray:
        names = tuple(names)
        if names != self._names:
            known = [(i, INDEX[n]) for i, n in enumerate(names) if n in INDEX]
            self._src = np.array([k[0] for k in known], int)
            self._dst = np.array([k[1] for k in known], int)
            self.unknown = tuple(n for n in names if n not in INDEX)
            self._names = names
        out = np.zeros(N_SHAPES)
        out[self._dst] = np.asarray(weights, float)[self._src]
        return out


def indices(names) -> np.ndarray:
    """Indices in :data:`ARKIT_NAMES` of ``names``; ``KeyError`` names an unknown one."""
    return np.array([INDEX[n] for n in names], int)
