"""The reconstruction stage over a whole capture and its output files (``facecap reconstruct``;
``facecap process`` calls :func:`write_reconstruction` after tracking).

Writes, in the output folder:

- ``markers_3d.csv``     ``frame,stamp_ns,marker,x_mm,y_mm,z_mm`` (camera optical frame)
- ``facial_motion.csv``  the same columns in the head frame (``facecap_head``)
- ``head_pose.csv``      ``frame,stamp_ns,qx,qy,qz,qw,x_mm,y_mm,z_mm`` (head in camera frame;
  no row for a frame without a pose)
- ``mirrors.yaml``       the planes (:mod:`.mirrors_file`)
- ``head_frame.yaml``    the head frame and neutral face (:mod:`.head_frame_file`; not written
  when no frame had three rigid markers in 3D)
- ``reconstruction.json`` a short report: planes, counts, residuals

CSV layouts are :mod:`facecap_common.csvfiles`'.
"""
from __future__ import annotations

import json
import time

import numpy as np

from facecap_common.camera import CameraIntrinsics
from facecap_common.csvfiles import HeadPoseWriter, Points3DWriter
from facecap_common.outputs import prepare_output_dir
from facecap_common.session import ReconstructionConfig, Session

from .head_frame_file import save_head_frame
from .mirrors_file import save_mirrors
from .reconstructor import reconstruct_frames

OUTPUT_FILES = ("markers_3d.csv", "facial_motion.csv", "head_pose.csv", "mirrors.yaml",
                "head_frame.yaml", "reconstruction.json")


def write_reconstruction(session: Session, frames, out_dir, *, force: bool = False,
                         camera: CameraIntrinsics | None = None,
                         config: ReconstructionConfig | None = None) -> dict:
    """Reconstruct ``frames`` (a list of :class:`~facecap_common.stages.Markers2D`) and write
    the stage's files to ``out_dir``; returns the report (also ``reconstruction.json``), the
    results under ``"results"`` and the wall times under ``"timing"`` (``reconstruct_s`` of
    which ``planes_s``, ``write_s``; neither in the file)."""
    out = prepare_output_dir(out_dir, OUTPUT_FILES, force)
    t0 = time.perf_counter()
    results, rec = reconstruct_frames(session, frames, camera, config)
    t1 = time.perf_counter()
    names = session.marker_names
    posed = 0
    with Points3DWriter(out / "markers_3d.csv", names) as w3, \
            Points3DWriter(out / "facial_motion.csv", names) as wf, \
            HeadPoseWriter(out / "head_pose.csv") as wp:
        for r in results:
            w3.write(r.frame, r.stamp_ns, r.markers_3d.xyz_m)
            if r.facial_motion is not None:
                wf.write(r.frame, r.stamp_ns, r.facial_motion.xyz_m)
            if r.head_pose is not None and np.isfinite(r.head_pose.R).all():
                wp.write(r.frame, r.stamp_ns, r.head_pose.R, r.head_pose.t_m)
                posed += 1
    save_mirrors(out / "mirrors.yaml", rec.mirrors, rec.report.method, rec.report.frames)
    head_frame = rec.head.head_frame()
    if head_frame is not None:
        save_head_frame(out / "head_frame.yaml", head_frame, session)
    else:
        (out / "head_frame.yaml").unlink(missing_ok=True)     # an earlier run's (--force)
    report = summary(results, rec)
    report["head_pose_frames"] = posed
    (out / "reconstruction.json").write_text(json.dumps(report, indent=2) + "\n")
    timing = {"reconstruct_s": t1 - t0, "planes_s": rec.report.elapsed_s,
              "write_s": time.perf_counter() - t1}
    return {**report, "results": results, "timing": timing}


def summary(results, rec) -> dict:
    """Counts and residuals of a reconstruction (the ``reconstruction.json`` report)."""
    valid = np.array([r.markers_3d.valid for r in results]).reshape(len(results), -1)
    resid = np.concatenate([r.markers_3d.residual_px for r in results]) if results \
        else np.zeros(0)
    rejected = sum(int(r.rejected.sum()) for r in results if r.rejected is not None)
    single = sum(int(r.single_view.sum()) for r in results if r.single_view is not None)
    held = sum(1 for r in results if r.head_pose is not None and r.head_pose.held)
    from_images = sum(1 for r in results if r.head_pose is not None and r.head_pose.from_images)
    rep = rec.report
    return {
        "frames": len(results),
        "method": rec.cfg.method,
        "planes": {"method": rep.method, "frames": rep.frames,
                   "correspondences": rep.correspondences,
                   "bundle_rms_before_px": rep.rms_before_px,
                   "bundle_rms_after_px": rep.rms_after_px, "solver": rep.message},
        "mirrors": {m.view: {"u": [round(float(v), 6) for v in m.u],
                             "d_mm": round(1000.0 * m.d_m, 3),
                             "residual_px": None if not np.isfinite(m.residual_px)
                             else round(float(m.residual_px), 3)} for m in rec.mirrors},
        "marker_frames_3d": int(valid.sum()),
        "rejected_residual": rejected,
        "single_view": single,
        "residual_px_median": None if not np.isfinite(resid).any()
        else round(float(np.nanmedian(resid)), 3),
        "residual_px_p95": None if not np.isfinite(resid).any()
        else round(float(np.nanpercentile(resid, 95)), 3),
        "head_pose_held_frames": held,
        "head_pose_from_images_frames": from_images,
    }
