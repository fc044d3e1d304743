"""``head_frame.yaml``: the head frame of a run (paper section 4.2's neutral frame), so that a
later take of the same rig and subject, or a reconstructor restarted mid-take, measures the
facial motion against the same neutral face.

    facecap_head_frame: 1
    session: sample
    neutral_frame: 0              # the frame that set the head frame
    origin_mm: [1.2, -3.4, 575.0] # the head frame origin (neutral rigid centroid), camera frame
    neutral_mm:                   # each marker's neutral position, head frame (null: not seen yet)
      brow_l_01: [-31.5, -52.0, -20.1]
    rigid:                        # the rigid set: its reference shape (head frame), the neutral
      ear_l_upper:                # frame's own positions, and the frames averaged into it
        reference_mm: [60.1, -5.2, 48.0]
        neutral_mm: [60.3, -5.0, 47.7]
        frames: 74
    last_pose:                    # the last posed frame: x_cam = R x_head + t (a node's
                                  # hand-over starts there; another take at the neutral pose)
      frame: 74
      stamp_ns: 2466666666
      q: [0.01, -0.05, 0.0, 0.998]   # qx, qy, qz, qw
      t_mm: [3.0, -2.1, 580.2]
    frame_period_ns: 33333333     # between frames: how old the last pose is when taken over

Axes are the camera optical frame's at the neutral frame (``facecap_head``). Loading checks
the file against the session: the rigid set must be the session's, every marker named must be
one of its markers (a marker the file does not name joins when it is first seen, as one
hidden in the neutral frame does). A malformed file is refused with one line naming the key.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from facecap_common.errors import FacecapError
from facecap_common.outputs import write_atomic
from facecap_common.session import Session
from facecap_common.yamlfile import read_facecap_file

from .head_pose import HeadFrame

FORMAT_VERSION = 1
MM = 1000.0
#: libyaml's emitter where PyYAML has it: the same text in ~1.4 ms instead of ~6.5 ms (a node's
#: hand-over folder gets the file every second, on the thread that reconstructs the frames)
DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


class HeadFrameFileError(FacecapError):
    """A head_frame.yaml file is missing, malformed or of another session."""


def _mm(v) -> list | None:
    v = np.asarray(v, float)
    return None if not np.isfinite(v).all() else [round(float(x) * MM, 6) for x in v]


def head_frame_dict(frame: HeadFrame, session: Session) -> dict:
    from scipy.spatial.transform import Rotation

    names = session.marker_names
    rigid = [names[i] for i in session.rigid_indices()]
    doc = {"facecap_head_frame": FORMAT_VERSION, "session": session.name,
           "neutral_frame": int(frame.neutral_frame), "origin_mm": _mm(frame.origin),
           "neutral_mm": {n: _mm(p) for n, p in zip(names, frame.neutral)},
           "rigid": {n: {"reference_mm": _mm(frame.rigid_head[k]),
                         "neutral_mm": _mm(frame.anchor[k]), "frames": int(frame.counts[k])}
                     for k, n in enumerate(rigid)}}
    if frame.last is not None:
        f, stamp, R, t = frame.last
        q = Rotation.from_matrix(np.asarray(R, float)).as_quat()
        doc["last_pose"] = {"frame": int(f), "stamp_ns": int(stamp),
                            "q": [round(float(x), 12) for x in q], "t_mm": _mm(t)}
    doc["frame_period_ns"] = int(frame.frame_period_ns)
    return doc


def save_head_frame(path, frame: HeadFrame, session: Session) -> None:
    """Write ``path`` atomically (a reader, e.g. a node starting while another writes it, sees
    the old file or the new one, never half of one)."""
    path = Path(path)
    text = "# facecap head frame (paper section 4.2), mm, camera optical frame at the neutral " \
           "frame\n" + yaml.dump(head_frame_dict(frame, session), Dumper=DUMPER,
                                 sort_keys=False, default_flow_style=None, width=100)
    try:
        write_atomic(path, text)
    except OSError as e:
        raise HeadFrameFileError(f"{path}: cannot write ({e.strerror})") from None


def load_head_frame(path, session: Session) -> HeadFrame:
    """The :class:`~.head_pose.HeadFrame` of a head_frame.yaml, checked against ``session``."""
    data = read_facecap_file(path, "head frame file", "facecap_head_frame", FORMAT_VERSION,
                             error=HeadFrameFileError, setting="reconstruction.head_frame_file",
                             writer="facecap reconstruct")
    where = str(path)
    names = session.marker_names
    rigid = [names[i] for i in session.rigid_indices()]
    origin = _point(data, "origin_mm", where, required=True)
    neutral = np.full((len(names), 3), np.nan)
    given = _mapping(data, "neutral_mm", where)
    for name, p in given.items():
        if name not in names:
            raise HeadFrameFileError(f"{where}: neutral_mm.{name}: not a marker of session "
                                     f"{session.name!r} (a head frame of another session?)")
        neutral[names.index(name)] = _point(given, name, f"{where}: neutral_mm")
    rig = _mapping(data, "rigid", where)
    if sorted(rig) != sorted(rigid):
        raise HeadFrameFileError(f"{where}: rigid: {', '.join(sorted(rig)) or 'none'}; the "
                                 f"session's rigid set is {', '.join(sorted(rigid))}")
    reference, anchor, counts = (np.full((len(rigid), 3), np.nan), np.full((len(rigid), 3),
                                 np.nan), np.zeros(len(rigid)))
    for k, name in enumerate(rigid):
        entry = rig[name]
        key = f"{where}: rigid.{name}"
        if not isinstance(entry, dict):
            raise HeadFrameFileError(f"{key}: expected reference_mm, neutral_mm and frames")
        reference[k] = _point(entry, "reference_mm", key)
        anchor[k] = _point(entry, "neutral_mm", key)
        counts[k] = _count(entry.get("frames", 0), f"{key}.frames")
    if np.isfinite(reference).all(1).sum() < 3:
        raise HeadFrameFileError(f"{where}: rigid: fewer than three reference positions (section "
                                 f"4.2 needs three to pose the head)")
    last = None
    if data.get("last_pose") is not None:
        last = _last_pose(data["last_pose"], f"{where}: last_pose")
    return HeadFrame(_count(data.get("neutral_frame", 0), f"{where}: neutral_frame"), origin,
                     neutral, reference, anchor, counts, last,
                     _count(data.get("frame_period_ns", 0), f"{where}: frame_period_ns"))


def _mapping(data: dict, key: str, where: str) -> dict:
    value = data.get(key)
    if not isinstance(value, dict):
        raise HeadFrameFileError(f"{where}: {key}: expected a mapping of marker name to "
                                 f"position")
    return value


def _point(data: dict, key: str, where: str, required: bool = False) -> np.ndarray:
    """A position in mm as metres (NaN for null, unless ``required``)."""
    value = data.get(key)
    if value is None and not required:
        return np.full(3, np.nan)
    try:
        p = np.asarray(value, float).reshape(3)
    except (TypeError, ValueError):
        p = np.full(3, np.nan)
    if not np.isfinite(p).all():
        raise HeadFrameFileError(f"{where}.{key}: expected [x, y, z] in mm, got {value!r}")
    return p / MM


def _count(value, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise HeadFrameFileError(f"{key}: expected a whole number >= 0, got {value!r}")
    return value


def _last_pose(p, key: str):
    from scipy.spatial.transform import Rotation

    if not isinstance(p, dict):
        raise HeadFrameFileError(f"{key}: expected frame, stamp_ns, q and t_mm")
    try:
        q = np.asarray(p.get("q"), float).reshape(4)
    except (TypeError, ValueError):
        q = np.full(4, np.nan)
    if not np.isfinite(q).all() or abs(np.linalg.norm(q) - 1.0) > 1e-3:
        raise HeadFrameFileError(f"{key}.q: expected a unit quaternion [qx, qy, qz, qw], got "
                                 f"{p.get('q')!r}")
    return (_count(p.get("frame"), f"{key}.frame"), _count(p.get("stamp_ns"), f"{key}.stamp_ns"),
            Rotation.from_quat(q).as_matrix(), _point(p, "t_mm", key, required=True))
