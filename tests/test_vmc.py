"""VMC (OSC over UDP) encoding: the VRM 0 mapping table, bundle sizes and contents decoded by
python-osc's own parser, and the head pose conversion to Unity's left-handed Y-up frame."""
from __future__ import annotations

import numpy as np
import pytest
from pythonosc.osc_bundle import OscBundle
from scipy.spatial.transform import Rotation

from facecap_animator.arkit import ARKIT_NAMES, INDEX, N_SHAPES
from facecap_animator.head_angles import head_rotation
from facecap_animator.vmc import (MAX_DATAGRAM_BYTES, VRM0_PRESETS, VRM0_TABLE, Naming,
                                  VmcEncoder, head_to_unity, vrm0_weights)

FLOAT32_TOL = 1e-6


def arkit(**weights) -> np.ndarray:
    w = np.zeros(N_SHAPES)
    for name, v in weights.items():
        w[INDEX[name]] = v
    return w


def presets(w) -> dict[str, float]:
    return dict(zip(VRM0_PRESETS, vrm0_weights(w)))


# (ARKit weights, expected VRM 0 presets (others 0)): one row per preset of the documented table.
VRM0_CASES = [
    (dict(jawOpen=1.0), dict(A=1.0)),
    (dict(jawOpen=1.0, mouthPucker=1.0), dict(A=0.5, U=1.0)),
    (dict(jawOpen=0.6, mouthClose=0.6), {}),
    (dict(mouthStretchLeft=1.0, mouthStretchRight=1.0), dict(I=1.0)),
    (dict(mouthSmileLeft=1.0, mouthSmileRight=1.0), dict(I=0.4, Fun=1.0)),
    (dict(mouthPucker=0.7), dict(U=0.7)),
    (dict(mouthLowerDownLeft=0.4, mouthLowerDownRight=0.4), dict(E=0.4)),
    (dict(mouthFunnel=0.8), dict(O=0.8)),
    (dict(cheekSquintLeft=1.0, cheekSquintRight=0.5), dict(Joy=0.75)),
    (dict(browDownLeft=1.0, browDownRight=1.0, noseSneerLeft=1.0, noseSneerRight=1.0),
     dict(Angry=1.0)),
    (dict(mouthFrownLeft=1.0, mouthFrownRight=1.0, browInnerUp=1.0), dict(Sorrow=1.0)),
    (dict(browInnerUp=1.0), dict(Sorrow=0.2)),
    # blinks: the common part and the remainders
    (dict(eyeBlinkLeft=0.8, eyeBlinkRight=0.3), dict(Blink=0.3, Blink_L=0.5)),
    (dict(eyeBlinkLeft=1.0, eyeBlinkRight=1.0), dict(Blink=1.0)),
    (dict(eyeBlinkRight=0.6), dict(Blink_R=0.6)),
]


@pytest.mark.parametrize("given, expected", VRM0_CASES)
def test_vrm0_table(given, expected):
    got = presets(arkit(**given))
    for name in VRM0_PRESETS:
        assert got[name] == pytest.approx(expected.get(name, 0.0), abs=1e-12), name


def test_vrm0_table_names_and_bounds():
    assert set(VRM0_TABLE) | {"Blink", "Blink_L", "Blink_R"} == set(VRM0_PRESETS)
    assert all(n in INDEX for row in VRM0_TABLE.values() for n in row)
    w = np.random.default_rng(0).uniform(0, 1, (200, N_SHAPES))
    out = np.array([vrm0_weights(x) for x in w])
    assert out.min() >= 0.0 and out.max() <= 1.0
    # blink + one-sided remainder = that eye's blink
    b = dict(zip(VRM0_PRESETS, out.T))
    assert np.allclose(b["Blink"] + b["Blink_L"], w[:, INDEX["eyeBlinkLeft"]])
    assert np.allclose(b["Blink"] + b["Blink_R"], w[:, INDEX["eyeBlinkRight"]])


def decode(datagrams) -> list[tuple[str, list]]:
    """Every message of the bundles, in order, by python-osc's parser."""
    out = []
    for d in datagrams:
        assert OscBundle.dgram_is_bundle(d)
        out += [(m.address, list(m.params)) for m in OscBundle(d)]
    return out


@pytest.mark.parametrize("naming", list(Naming))
def test_frame_bundles(naming):
    enc = VmcEncoder(naming)
    w = np.linspace(0.0, 1.0, N_SHAPES)
    head = head_to_unity(head_rotation([0.2, -0.1, 0.05]), [0.01, -0.02, 0.003])
    datagrams = enc.encode(w, 1.25, head)
    assert all(len(d) <= MAX_DATAGRAM_BYTES < 1500 for d in datagrams)
    msgs = decode(datagrams)
    addresses = [a for a, _ in msgs]
    assert addresses[:3] == ["/VMC/Ext/OK", "/VMC/Ext/T", "/VMC/Ext/Bone/Pos"]
    assert addresses[-1] == "/VMC/Ext/Blend/Apply" and msgs[-1][1] == []
    assert msgs[0][1] == [1, 3, 0, 1]
    assert msgs[1][1] == [pytest.approx(1.25)]
    bone = msgs[2][1]
    assert bone[0] == "Head"
    assert np.allclose(bone[1:4], head[0], atol=FLOAT32_TOL)
    assert np.allclose(bone[4:], head[1], atol=FLOAT32_TOL)
    vals = [p for a, p in msgs if a == "/VMC/Ext/Blend/Val"]
    expected_names = ARKIT_NAMES if naming is Naming.PERFECT_SYNC else VRM0_PRESETS
    assert [p[0] for p in vals] == list(expected_names)
    expected = w if naming is Naming.PERFECT_SYNC else vrm0_weights(w)
    assert np.allclose([p[1] for p in vals], expected, atol=FLOAT32_TOL)
    if naming is Naming.PERFECT_SYNC:
        assert len(datagrams) >= 2      # 52 shapes do not fit one 1472-byte bundle


def test_no_head_and_small_datagrams():
    enc = VmcEncoder(Naming.PERFECT_SYNC, max_datagram=300)
    datagrams = enc.encode(np.full(N_SHAPES, 0.5), 0.0, None, tracking=False)
    assert all(len(d) <= 300 for d in datagrams)
    msgs = decode(datagrams)
    assert "/VMC/Ext/Bone/Pos" not in [a for a, _ in msgs]
    assert msgs[0][1][-1] == 0      # tracking status: lost
    assert len([a for a, _ in msgs if a == "/VMC/Ext/Blend/Val"]) == N_SHAPES
    with pytest.raises(ValueError):
        VmcEncoder(Naming.PERFECT_SYNC, max_datagram=40)


def test_weights_are_clipped():
    enc = VmcEncoder(Naming.PERFECT_SYNC)
    vals = [p[1] for a, p in decode(enc.encode(np.full(N_SHAPES, 1.7), 0.0))
            if a == "/VMC/Ext/Blend/Val"]
    assert max(vals) == 1.0


UNITY_FORWARD, UNITY_UP = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])


def unity_rotate(q, v):
    """A Unity quaternion (x, y, z, w) applied to a Unity vector (Quaternion * Vector3)."""
    return Rotation.from_quat(q).apply(v)


def test_unity_head_conversion():
    # the subject turns to their left: the avatar's forward (+Z) turns toward its left (-X)
    _, q = head_to_unity(head_rotation([0.4, 0.0, 0.0]), np.zeros(3))
    f = unity_rotate(q, UNITY_FORWARD)
    assert f[0] == pytest.approx(-np.sin(0.4)) and f[2] == pytest.approx(np.cos(0.4))
    # the subject looks down (pitch > 0): the avatar's forward dips (-Y)
    _, q = head_to_unity(head_rotation([0.0, 0.3, 0.0]), np.zeros(3))
    assert unity_rotate(q, UNITY_FORWARD)[1] == pytest.approx(-np.sin(0.3))
    # the subject tilts toward their right shoulder: the avatar's up leans to its right (+X)
    _, q = head_to_unity(head_rotation([0.0, 0.0, 0.2]), np.zeros(3))
    assert unity_rotate(q, UNITY_UP)[0] == pytest.approx(np.sin(0.2))
    # the head moves to the subject's left (+x head), up (-y) and toward the camera (-z):
    # to the avatar's left (-X), up (+Y) and forward (+Z)
    p, q = head_to_unity(np.eye(3), [0.01, -0.02, -0.03])
    assert np.allclose(p, [-0.01, 0.02, 0.03])
    assert np.allclose(q, [0, 0, 0, 1])
