"""Layouts of ``/facecap/blendshapes`` and ``/facecap/face_joint_commands`` (JointState).

``/facecap/blendshapes``: one message per frame, stamped with the facial motion's stamp;
    name      the shape names (ARKit's 52 in Apple's order, ``facecap_animator.arkit``)
    position  the weights in [0, 1], one per name
    velocity, effort  empty
:func:`blendshapes_to_msg` / :func:`blendshapes_from_msg` convert a
:class:`~facecap_common.stages.Blendshapes`.

``/facecap/face_joint_commands``: joint position commands of a robot face (radians or metres as
the robot's joints are), one message per frame:
    name      joint names (the retargeting file's order)
    position  commanded positions, within the joints' limits
    velocity  the commanded velocities (position change per second), within the velocity limits
    effort    empty
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState

from ..errors import FacecapError
from ..stages import Blendshapes
from .header import header, stamp_ns


class JointStateLayoutError(FacecapError, ValueError):
    """A JointState that does not have the topic's layout (lengths, values)."""


def blendshapes_to_msg(b: Blendshapes, frame_id: str = "") -> JointState:
    msg = JointState()
    msg.header = header(b.stamp_ns, frame_id)
    msg.name = [str(n) for n in b.names]
    msg.position = np.asarray(b.weights, float).tolist()
    return msg


def blendshapes_from_msg(msg: JointState, frame: int = 0) -> Blendshapes:
    """The weights of a ``blendshapes`` message; :class:`JointStateLayoutError` when the names
    and positions differ in number or a weight is not finite."""
    names = tuple(msg.name)
    weights = np.asarray(msg.position, float)
    if len(names) != len(weights):
        raise JointStateLayoutError(f"{len(names)} names but {len(weights)} positions")
    if not np.isfinite(weights).all():
        bad = names[int(np.flatnonzero(~np.isfinite(weights))[0])]
        raise JointStateLayoutError(f"weight of {bad!r} is not finite")
    return Blendshapes(frame, stamp_ns(msg.header), names, weights)


def joint_commands_to_msg(names, positions, velocities, stamp: int,
                          frame_id: str = "") -> JointState:
    """``names`` (J,), ``positions`` (J,), ``velocities`` (J,), ``stamp`` in ns."""
    msg = JointState()
    msg.header = header(stamp, frame_id)
    msg.name = [str(n) for n in names]
    msg.position = np.asarray(positions, float).tolist()
    msg.velocity = np.asarray(velocities, float).tolist()
    return msg


def joint_commands_from_msg(msg: JointState):
    """(names (J,), positions (J,), velocities (J,), stamp_ns) of a joint command message."""
    names = tuple(msg.name)
    pos = np.asarray(msg.position, float)
    vel = np.asarray(msg.velocity, float) if len(msg.velocity) else np.zeros(len(names))
    if not len(names) == len(pos) == len(vel):
        raise JointStateLayoutError(f"{len(names)} names, {len(pos)} positions and "
                                    f"{len(vel)} velocities")
    return names, pos, vel, stamp_ns(msg.header)
