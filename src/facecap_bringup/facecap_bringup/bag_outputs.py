"""The offline files of a bag the live graph recorded (``facecap demo``; DESIGN.md's "Offline
files"): what ``facecap process`` writes, taken from the recorded topics instead of computed.

:func:`write_bag_outputs` reads ``markers_2d``, ``markers_3d``, ``head_pose``,
``face_mesh/vertices`` and ``blendshapes`` from the bag and writes ``markers_2d.csv``,
``markers_3d.csv``, ``head_pose.csv``, ``blendshapes.csv``, ``markers.c3d``, ``face.glb`` and
``facecap.rrd`` (the recorded images with every stage) through the same writers as
``facecap process``. Messages are taken in stamp order; a topic that was not recorded is skipped
(its files are not written) and said so in the summary.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from facecap_common import topics
from facecap_common.bag import BagReader
from facecap_common.csvfiles import (BlendshapesWriter, HeadPoseWriter, Markers2DWriter,
                                     Points3DWriter)
from facecap_common.session import Session

NS = topics.NAMESPACE
OUTPUT_FILES = ("markers_2d.csv", "markers_3d.csv", "head_pose.csv", "blendshapes.csv",
                "markers.c3d", "face.glb", "facecap.rrd")


def _by_stamp(reader: BagReader, topic: str) -> list:
    from facecap_common.wire.header import stamp_ns
    if topic not in reader.topics():
        return []
    msgs = [(stamp_ns(msg.header), msg) for _, msg, _, _ in reader.messages(topics=[topic])]
    msgs.sort(key=lambda sm: sm[0])
    return msgs


def write_bag_outputs(bag, session: Session, out) -> dict:
    """Every offline file that the bag's topics give, into the folder ``out``; returns
    {file: what it holds} and {"skipped": [...]}."""
    from facecap_animator.arkit import ARKIT_NAMES
    from facecap_animator.export_gltf import export_glb
    from facecap_animator.face_model import generic_model
    from facecap_common.wire.blendshapes import blendshapes_from_msg
    from facecap_common.wire.markers import markers_2d_from_msg, markers_3d_stage_from_msg
    from facecap_common.wire.mesh import vertices_from_cloud
    from facecap_common.wire.pose import pose_from_msg

    from .exports import write_c3d
    from .verbs.export import rate_of

    out = Path(out)
    reader = BagReader(bag)
    names, n = session.marker_names, len(session.markers)
    summary: dict = {"skipped": []}
    frame_of = {s: i for i, (s, _) in enumerate(_by_stamp(reader, f"{NS}/"
                                                          f"{topics.IMAGE_COMPRESSED}"))}
    m2 = [markers_2d_from_msg(msg, n, frame_of.get(s, i))
          for i, (s, msg) in enumerate(_by_stamp(reader, f"{NS}/{topics.MARKERS_2D}"))]
    m3 = [markers_3d_stage_from_msg(msg, n, frame_of.get(s, i))
          for i, (s, msg) in enumerate(_by_stamp(reader, f"{NS}/{topics.MARKERS_3D}"))]
    poses = [(s, *pose_from_msg(msg)) for s, msg in _by_stamp(reader, f"{NS}/"
                                                                   f"{topics.HEAD_POSE}")]
    meshes = [vertices_from_cloud(msg) for _, msg in
              _by_stamp(reader, f"{NS}/{topics.FACE_MESH_VERTICES}")]
    shapes = [blendshapes_from_msg(msg) for _, msg in
              _by_stamp(reader, f"{NS}/{topics.BLENDSHAPES}")]
    if m2:
        with Markers2DWriter(out / "markers_2d.csv", names) as w:
            for m in m2:
                w.write(m)
        summary["markers_2d.csv"] = f"{len(m2)} frames"
    if m3:
        with Points3DWriter(out / "markers_3d.csv", names) as w:
            for m in m3:
                w.write(m.frame, m.stamp_ns, m.xyz_m)
        stamps = np.array([m.stamp_ns for m in m3], np.int64)
        summary["markers.c3d"] = write_c3d(out / "markers.c3d",
                                           np.array([m.xyz_m for m in m3]), names,
                                           rate_of(stamps))
        summary["markers_3d.csv"] = f"{len(m3)} frames"
    if poses:
        with HeadPoseWriter(out / "head_pose.csv") as w:
            for s, R, t in poses:
                w.write(frame_of.get(s, -1), s, R, t)
        summary["head_pose.csv"] = f"{len(poses)} frames"
    if shapes:
        with BlendshapesWriter(out / "blendshapes.csv", ARKIT_NAMES) as w:
            index = {nm: i for i, nm in enumerate(ARKIT_NAMES)}
            for b in shapes:
                weights = np.zeros(len(ARKIT_NAMES))
                for nm, v in zip(b.names, b.weights):
                    if nm in index:
                        weights[index[nm]] = v
                w.write(frame_of.get(b.stamp_ns, -1), b.stamp_ns, weights)
        summary["blendshapes.csv"] = f"{len(shapes)} frames"
    if meshes:
        model = generic_model()
        glb = export_glb(out / "face.glb", model, np.array([v for v, _ in meshes]),
                         [s for _, s in meshes])
        summary["face.glb"] = f"{glb['frames']} frames, {glb['morph_targets']} morph targets"
    for name in OUTPUT_FILES[:-1]:
        if name not in summary:
            summary["skipped"].append(name)
    summary["facecap.rrd"] = _write_rrd(out / "facecap.rrd", session, reader, frame_of, m2, m3,
                                        poses, meshes, shapes)
    return summary


def _write_rrd(path: Path, session: Session, reader: BagReader, frame_of: dict, m2, m3,
               poses, meshes, shapes) -> str:
    """The recorded images and every stage on one timeline (the frame index of the image with
    the same stamp)."""
    from facecap_animator.face_model import generic_model

    from .rerun_log import RerunLog

    triangles = generic_model().triangles if meshes else None
    with RerunLog(session, save=path, columns=True) as log:
        for s, msg in _by_stamp(reader, f"{NS}/{topics.IMAGE_COMPRESSED}"):
            log.set_frame(frame_of[s], s)
            log.log_image(jpeg=bytes(msg.data))
        for m in m2:
            log.set_frame(m.frame, m.stamp_ns)
            log.log_markers_2d(m)
        for m in m3:
            log.set_frame(m.frame, m.stamp_ns)
            log.log_markers_3d(m.xyz_m)
        for s, R, t in poses:
            log.set_frame(frame_of.get(s, 0), s)
            log.log_head_pose(R, t)
        for v, s in meshes:
            log.set_frame(frame_of.get(s, 0), s)
            log.log_face_mesh(v, triangles)
        for b in shapes:
            log.set_frame(frame_of.get(b.stamp_ns, 0), b.stamp_ns)
            log.log_blendshapes(b)
    return f"{len(frame_of)} images"
