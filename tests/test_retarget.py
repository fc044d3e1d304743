"""Robot face retargeting: the shipped example, position and velocity limits, stamps, one-line
errors for malformed files; and the head angles' signs (REP 103 subject frame)."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from facecap_animator.arkit import INDEX, N_SHAPES
from facecap_animator.head_angles import head_rotation, head_ypr
from facecap_animator.retarget import (EXAMPLE_FILE, RetargetError, Retargeter, load_retarget,
                                       parse_retarget)

FRAME_NS = 16_666_667     # 60 Hz
SIMPLE_FACE_JOINTS = ("jaw", "brow_left", "brow_right", "lip_corner_left", "lip_corner_right",
                      "eyelid_left", "eyelid_right", "neck_pan", "neck_tilt")


def shapes(**weights) -> np.ndarray:
    w = np.zeros(N_SHAPES)
    for name, v in weights.items():
        w[INDEX[name]] = v
    return w


def one_joint(**spec) -> dict:
    joint = {"offset": 0.0, "limits": [-1.0, 1.0], "max_velocity": 2.0,
             "inputs": {"jawOpen": 1.0}}
    joint.update(spec)
    return {"facecap_retarget": 1, "joints": {"j": joint}}


def test_example_file():
    m = load_retarget(EXAMPLE_FILE)
    assert m.names == SIMPLE_FACE_JOINTS
    assert np.all(m.lower <= m.offset) and np.all(m.offset <= m.upper)
    r = Retargeter(m)
    # a full smile on the subject's left pulls only the left lip corner up
    t = dict(zip(m.names, r.target(shapes(mouthSmileLeft=1.0), np.zeros(3))))
    assert t["lip_corner_left"] > 0.4 and t["lip_corner_right"] == 0.0
    t = dict(zip(m.names, r.target(np.zeros(N_SHAPES), [0.3, -0.2, 0.0])))
    assert t["neck_pan"] == pytest.approx(0.3) and t["neck_tilt"] == pytest.approx(-0.2)


def test_position_limits():
    r = Retargeter(parse_retarget(one_joint(limits=[-0.2, 0.5], inputs={"jawOpen": 2.0,
                                                                       "head_yaw": 1.0})))
    assert r.target(shapes(jawOpen=1.0), [0.0, 0, 0])[0] == 0.5
    assert r.target(shapes(), [-3.0, 0, 0])[0] == -0.2
    # held through many frames: never outside the limits
    stamp, rng = 0, np.random.default_rng(0)
    for _ in range(300):
        stamp += FRAME_NS
        cmd = r.update(rng.uniform(0, 1, N_SHAPES), rng.uniform(-2, 2, 3), stamp)
        assert -0.2 <= cmd.position[0] <= 0.5


def test_velocity_limit():
    r = Retargeter(parse_retarget(one_joint(max_velocity=3.0)))
    first = r.update(shapes(jawOpen=1.0), None, 0)
    assert first.position[0] == 0.0 and first.velocity[0] == 0.0    # starts at the offset
    positions = [0.0]
    for k in range(1, 40):
        cmd = r.update(shapes(jawOpen=1.0), None, k * FRAME_NS)
        step = cmd.position[0] - positions[-1]
        assert step <= 3.0 * FRAME_NS * 1e-9 + 1e-12
        assert abs(cmd.velocity[0]) <= 3.0 + 1e-9
        assert cmd.velocity[0] == pytest.approx(step / (FRAME_NS * 1e-9))
        positions.append(cmd.position[0])
    # 1.0 at 3/s takes 1/3 s = 20 frames, then it holds
    assert positions[19] < 1.0 and positions[21] == pytest.approx(1.0)
    assert positions[-1] == pytest.approx(1.0)


def test_stamps_that_do_not_advance():
    r = Retargeter(parse_retarget(one_joint(max_velocity=3.0)))
    r.update(shapes(), None, 10 * FRAME_NS)
    a = r.update(shapes(jawOpen=1.0), None, 11 * FRAME_NS).position[0]
    b = r.update(shapes(jawOpen=1.0), None, 11 * FRAME_NS)           # repeated stamp
    assert b.position[0] == a and b.velocity[0] == 0.0
    c = r.update(shapes(jawOpen=1.0), None, 2 * FRAME_NS)            # a looped bag restarts
    assert c.position[0] == a
    d = r.update(shapes(jawOpen=1.0), None, 3 * FRAME_NS)            # ... and moves on from it
    assert d.position[0] == pytest.approx(a + 3.0 * FRAME_NS * 1e-9)


def test_head_angles_signs():
    """Independent of head_rotation: rotations built in the head frame (y down, face -z)."""
    a = 0.3
    c, s = np.cos(a), np.sin(a)
    # turning to the subject's left: the face direction (-z) swings toward +x (their left)
    turn_left = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    assert (turn_left @ [0, 0, -1])[0] > 0
    assert np.allclose(head_ypr(turn_left), [a, 0, 0])
    # looking down: the face direction swings toward +y (down)
    look_down = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    assert (look_down @ [0, 0, -1])[1] > 0
    assert np.allclose(head_ypr(look_down), [0, a, 0])
    # tilting toward the right shoulder: the top of the head (-y) swings toward -x (their right)
    tilt_right = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
    assert (tilt_right @ [0, -1, 0])[0] < 0
    assert np.allclose(head_ypr(tilt_right), [0, 0, a])
    ypr = [0.2, -0.3, 0.1]
    assert np.allclose(head_ypr(head_rotation(ypr)), ypr)


BAD_FILES = [
    (None, "expected a mapping"),
    ({"joints": {}}, "facecap_retarget: missing"),
    ({"facecap_retarget": 2, "joints": {"j": {}}}, "expected 1"),
    ({"facecap_retarget": 1, "joints": {}}, "joints: expected a mapping of joint names"),
    ({"facecap_retarget": 1, "joint": {}}, "unknown key (did you mean 'joints'?)"),
    (one_joint(inputs={"jawOpn": 1.0}), "joints.j.inputs.jawOpn: unknown key "
                                        "(did you mean 'jawOpen'?)"),
    (one_joint(inputs={"jawOpen": "lots"}), "joints.j.inputs.jawOpen: expected a finite number"),
    (one_joint(limits=[1.0, -1.0]), "joints.j.limits: lower 1 must be below upper -1"),
    (one_joint(limits=[0.0]), "joints.j.limits: expected [lower, upper]"),
    (one_joint(offset=3.0), "joints.j.offset: 3 is outside the limits [-1, 1]"),
    (one_joint(max_velocity=0), "joints.j.max_velocity: must be > 0"),
    (one_joint(max_velocity=float("nan")), "joints.j.max_velocity: expected a finite number"),
    (one_joint(velocity=1.0), "joints.j.velocity: unknown key"),
]


@pytest.mark.parametrize("data, message", BAD_FILES)
def test_malformed_files(tmp_path, data, message):
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RetargetError) as e:
        load_retarget(path)
    text = str(e.value)
    assert message in text and text.startswith(str(path)) and "\n" not in text


def test_missing_and_invalid_yaml(tmp_path):
    with pytest.raises(RetargetError, match="retargeting file not found"):
        load_retarget(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("joints: [\n")
    with pytest.raises(RetargetError, match="not valid YAML"):
        load_retarget(bad)
