"""Retargeting blendshape weights and head angles onto the joints of a robot face.

A retargeting file (YAML, e.g. ``facecap_animator/data/retarget_simple_face.yaml``) names each
joint with a linear map of the inputs, an offset, position limits and a velocity limit::

    facecap_retarget: 1
    joints:
      jaw:                       # joint name, as the robot's controller knows it
        offset: 0.0              # position at the neutral face (inputs all 0)
        limits: [0.0, 0.45]      # [lower, upper] position limits
        max_velocity: 4.0        # |position change| per second
        inputs: {jawOpen: 0.45}  # position = offset + sum(gain * input)

Inputs are the 52 ARKit weights (0..1, :data:`~facecap_animator.arkit.ARKIT_NAMES`) and
``head_yaw``, ``head_pitch``, ``head_roll`` (radians, REP 103 subject frame:
:func:`~facecap_animator.head_angles.head_ypr`). Units of the joints are the robot's (radians
for a revolute joint). A malformed file is refused with one line naming the file, the key and
the problem, as the session file is.

Per frame (:meth:`Retargeter.update`): target = clip(offset + G @ inputs, limits); the command
moves toward the target by at most ``max_velocity * dt`` (dt from the frames' stamps), so a
glitch in the capture never slews a servo faster than its limit. The joints start at their
offsets (the neutral face).
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facecap_common.errors import FacecapError, SessionError
from facecap_common.yamlfile import read_yaml

from .arkit import ARKIT_NAMES, N_SHAPES
from .head_angles import HEAD_ANGLE_NAMES

FORMAT_KEY = "facecap_retarget"
FORMAT_VERSION = 1
INPUT_NAMES = ARKIT_NAMES + HEAD_ANGLE_NAMES     # (55,) the columns of the gain matrix
_INPUT_INDEX = {n: i for i, n in enumerate(INPUT_NAMES)}
_JOINT_KEYS = ("offset", "limits", "max_velocity", "inputs")
_TOP_KEYS = (FORMAT_KEY, "joints")
# Longest quoted value in an error message (a user's pasted blob must not flood the terminal).
MAX_QUOTE_CHARS = 40
EXAMPLE_FILE = Path(__file__).parent / "data" / "retarget_simple_face.yaml"


class RetargetError(FacecapError, ValueError):
    """The retargeting file is missing or malformed."""


@dataclass(frozen=True)
class JointMap:
    """The parsed retargeting file: names (J,), offset/lower/upper/max_velocity (J,),
    gains (J, 55) over :data:`INPUT_NAMES`."""

    names: tuple
    offset: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    max_velocity: np.ndarray
    gains: np.ndarray


@dataclass(frozen=True)
class JointCommand:
    """Commands of one frame: positions and velocities (J,) of :attr:`JointMap.names`."""

    stamp_ns: int
    names: tuple
    position: np.ndarray
    velocity: np.ndarray


def load_retarget(path) -> JointMap:
    """Read and validate a retargeting file; :class:`RetargetError` with one line if malformed."""
    try:
        data = read_yaml(path, "retargeting file")
    except SessionError as e:
        raise RetargetError(str(e)) from None
    return parse_retarget(data, str(path))


def _r(value) -> str:
    text = repr(value)
    return text if len(text) <= MAX_QUOTE_CHARS else text[:MAX_QUOTE_CHARS - 3] + "..."


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise RetargetError(f"{where}: expected a finite number, got {_r(value)}")
    return float(value)


def _keys(value, where: str, allowed, required=(), allowed_text: str | None = None) -> dict:
    if not isinstance(value, dict):
        kind = "nothing" if value is None else type(value).__name__
        raise RetargetError(f"{where}: expected a mapping, got {kind}")
    for k in value:
        if k not in allowed:
            hint = difflib.get_close_matches(str(k), allowed, n=1)
            why = f" (did you mean '{hint[0]}'?)" if hint else \
                f" (allowed: {allowed_text or ', '.join(allowed)})"
            raise RetargetError(f"{where}.{str(k)[:MAX_QUOTE_CHARS]}: unknown key{why}")
    for k in required:
        if k not in value:
            raise RetargetError(f"{where}.{k}: missing (required)")
    return value


def parse_retarget(data, where: str = "retargeting file") -> JointMap:
    """A :class:`JointMap` of the parsed YAML ``data``; ``where`` names the file in errors."""
    top = _keys(data, where, _TOP_KEYS, required=_TOP_KEYS)
    if top[FORMAT_KEY] != FORMAT_VERSION:
        raise RetargetError(f"{where}: {FORMAT_KEY}: expected {FORMAT_VERSION}, "
                            f"got {_r(top[FORMAT_KEY])}")
    joints = top["joints"]
    if not isinstance(joints, dict) or not joints:
        raise RetargetError(f"{where}: joints: expected a mapping of joint names, got "
                            f"{_r(joints)}")
    names, offset, lower, upper, vmax, gains = [], [], [], [], [], []
    for name, spec in joints.items():
        key = f"{where}: joints.{name}"
        if not isinstance(name, str) or not name.strip():
            raise RetargetError(f"{where}: joints: joint name {_r(name)} is not a string")
        _keys(spec, key, _JOINT_KEYS, required=("limits", "max_velocity", "inputs"))
        limits = spec["limits"]
        if not isinstance(limits, (list, tuple)) or len(limits) != 2:
            raise RetargetError(f"{key}.limits: expected [lower, upper], got {_r(limits)}")
        lo, hi = _number(limits[0], key + ".limits[0]"), _number(limits[1], key + ".limits[1]")
        if not lo < hi:
            raise RetargetError(f"{key}.limits: lower {lo:g} must be below upper {hi:g}")
        off = _number(spec.get("offset", 0.0), key + ".offset")
        if not lo <= off <= hi:
            raise RetargetError(f"{key}.offset: {off:g} is outside the limits [{lo:g}, {hi:g}]")
        v = _number(spec["max_velocity"], key + ".max_velocity")
        if v <= 0:
            raise RetargetError(f"{key}.max_velocity: must be > 0, got {v:g}")
        inputs = spec["inputs"]
        _keys(inputs, key + ".inputs", INPUT_NAMES,
              allowed_text="the 52 ARKit names, head_yaw, head_pitch, head_roll")
        row = np.zeros(len(INPUT_NAMES))
        for inp, gain in inputs.items():
            row[_INPUT_INDEX[inp]] = _number(gain, f"{key}.inputs.{inp}")
        names.append(name)
        offset.append(off)
        lower.append(lo)
        upper.append(hi)
        vmax.append(v)
        gains.append(row)
    return JointMap(tuple(names), np.array(offset), np.array(lower), np.array(upper),
                    np.array(vmax), np.array(gains))


class Retargeter:
    """The stage core of the ``face_joints`` node: weights + head angles -> joint commands."""

    def __init__(self, joint_map: JointMap):
        self.map = joint_map
        self._position = joint_map.offset.copy()
        self._stamp: int | None = None
        self._inputs = np.zeros(len(INPUT_NAMES))

    def target(self, weights: np.ndarray, head_ypr=None) -> np.ndarray:
        """(J,) the limited target positions of (52,) weights and (3,) head angles (or None:
        the last head angles given, initially 0)."""
        self._inputs[:N_SHAPES] = weights
        if head_ypr is not None:
            self._inputs[N_SHAPES:] = head_ypr
        m = self.map
        return np.clip(m.offset + m.gains @ self._inputs, m.lower, m.upper)

    def update(self, weights: np.ndarray, head_ypr, stamp_ns: int) -> JointCommand:
        """The commands of one frame. The step toward the target is at most
        ``max_velocity * dt``, dt the time since the previous frame's stamp; a stamp that does not
        advance (repeated, or time going back as a looped bag restarts) moves nothing."""
        target = self.target(weights, head_ypr)
        if self._stamp is None:
            dt = 0.0
        else:
            dt = (int(stamp_ns) - self._stamp) * 1e-9
        if dt > 0:
            step = np.clip(target - self._position, -self.map.max_velocity * dt,
                           self.map.max_velocity * dt)
            velocity = step / dt
            self._position = self._position + step
        else:
            velocity = np.zeros_like(self._position)
        if self._stamp is None or dt > 0 or int(stamp_ns) < self._stamp:
            self._stamp = int(stamp_ns)
        return JointCommand(int(stamp_ns), self.map.names, self._position.copy(), velocity)
