"""The offline pipeline: the stage cores chained for a whole capture (DESIGN.md, "one core, two
drivers").

:class:`Pipeline` holds one instance of each stage core that exists and feeds a frame through
them; the ROS nodes run the very same core objects one per process. :func:`process_capture` is
the offline driver behind ``facecap process``: it reads every frame of a video, image folder or
bag, runs the pipeline deterministically and writes each stage's files (:class:`Outputs`).
Stages today: tracking (paper section 3). Later stages add an attribute to :class:`Pipeline`,
a field to :class:`FrameResult` and their files to :class:`Outputs`; nothing else changes.
"""
from __future__ import annotations

import json
import sys
import time
from collections import defaultdict
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facecap_common import qos, topics
from facecap_common.csvfiles import BlendshapesWriter, Markers2DWriter
from facecap_common.errors import FacecapError
from facecap_common.session import VIEWS, Session
from facecap_common.stages import Markers2D
from facecap_geometry.offline import OUTPUT_FILES as RECONSTRUCTION_FILES
from facecap_geometry.offline import write_reconstruction
from facecap_tracker.sources import open_source
from facecap_tracker.tracker import MarkerTracker

#: files of ``facecap process`` (DESIGN.md, "Offline files"), by stage
TRACKING_FILES = ("markers_2d.csv",)
ANIMATION_FILES = ("face.glb", "blendshapes.csv")
EXPORT_FILES = ("markers.c3d",)
# Ground-truth topic of a rig bag (facecap sim --bag) compared against the tracker in the report.
GT_MARKERS_2D_TOPIC = "/facecap/ground_truth/markers_2d"
# Measured-vs-truth distance above which a marker-view counts as a gross error (px).
GROSS_ERROR_PX = 3.0
# JPEG quality of the images recorded into DIR/capture.mcap and DIR/facecap.rrd (a raw 720x480
# frame is 1 MB; at this quality ~40 kB, with no visible loss at the markers).
IMAGE_JPEG_QUALITY = 85
# report.json lists the blendshapes whose peak weight over the take reaches this.
BLENDSHAPE_REPORTED = 0.1
# Progress line: refresh at most this often (s).
PROGRESS_PERIOD_S = 0.5


class StageClock:
    """Wall time of one ``facecap process`` run by stage and part (``time.perf_counter``).

    ``frame(stage, part)`` times work done once per frame (reading, a stage core's ``update``,
    writing the frame's rows and messages): it scales with the take. ``once(stage, part)``
    times work paid once per run whatever its length (opening the files, building the face
    model, the mirror-plane estimate, the exports and flushes at the end). :meth:`report` turns
    both into ms/frame per stage and the fixed seconds, so a long take's speed is
    ``fixed_s + frames * per_frame_ms`` (report.json ``timing``)."""

    def __init__(self):
        self.per_frame: dict = defaultdict(float)      # (stage, part) -> s over the run
        self.fixed: dict = defaultdict(float)          # (stage, part) -> s
        self.t0 = time.perf_counter()

    def frame(self, stage: str, part: str):
        """Time a block of per-frame work (a context manager)."""
        return _adding_time(self.per_frame, (stage, part))

    def once(self, stage: str, part: str):
        """Time a block of once-per-run work (a context manager)."""
        return _adding_time(self.fixed, (stage, part))

    def report(self, frames: int, rate_hz: float, startup_s: float | None = None) -> dict:
        """``per_frame_ms`` {stage: {part: ms}} and its ``total``; ``fixed_s`` {stage.part: s}
        with ``startup`` (interpreter and imports before the pipeline, when known) and
        ``other`` (what neither clock saw: the report, the ground truth); ``wall_s``; and the
        speeds against real time at ``rate_hz``: of this run (``x_real_time``) and of a long
        take where the fixed costs vanish (``steady_x_real_time``)."""
        pipeline_s = time.perf_counter() - self.t0
        n = max(frames, 1)
        per_frame: dict = {}
        for (stage, part), s in self.per_frame.items():
            per_frame.setdefault(stage, {})[part] = round(1000.0 * s / n, 3)
        frame_ms = 1000.0 * sum(self.per_frame.values()) / n
        per_frame["total"] = round(frame_ms, 3)
        fixed = {f"{stage}.{part}": round(s, 3) for (stage, part), s in self.fixed.items()}
        seen = sum(self.per_frame.values()) + sum(self.fixed.values())
        fixed["other"] = round(max(pipeline_s - seen, 0.0), 3)
        wall = pipeline_s
        if startup_s is not None:
            fixed["startup"] = round(startup_s, 3)
            wall += startup_s
        period_ms = 1000.0 / rate_hz
        return {"frames": frames, "rate_hz": round(rate_hz, 3), "per_frame_ms": per_frame,
                "fixed_s": fixed, "fixed_total_s": round(wall - frame_ms * frames / 1000, 3),
                "wall_s": round(wall, 3),
                "x_real_time": round(frames * period_ms / 1000 / wall, 3) if wall else None,
                "steady_x_real_time": round(period_ms / frame_ms, 3) if frame_ms else None}


@contextmanager
def _adding_time(totals: dict, key):
    """Add the wall time of the block to ``totals[key]``."""
    t = time.perf_counter()
    try:
        yield
    finally:
        totals[key] += time.perf_counter() - t


class Progress:
    """``frame i/N, x fps, ETA`` on stderr: redrawn in place on a terminal, every 10 % else."""

    def __init__(self, total: int | None, label: str, stream=None):
        self.total, self.label = total, label
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.monotonic()
        self._last = 0.0
        self._last_decile = -1

    def update(self, done: int) -> None:
        now = time.monotonic()
        fps = done / (now - self.t0) if now > self.t0 else 0.0
        if self.total:
            eta = (self.total - done) / fps if fps > 0 else float("nan")
            text = (f"{self.label}: frame {done}/{self.total} "
                    f"({100 * done / self.total:3.0f} %), {fps:.1f} fps, ETA {eta:.0f} s")
            decile = int(10 * done / self.total)
        else:
            text, decile = f"{self.label}: frame {done}, {fps:.1f} fps", done // 100
        if self.tty:
            if now - self._last >= PROGRESS_PERIOD_S:
                self._last = now
                print("\r" + text, end="", file=self.stream, flush=True)
        elif decile != self._last_decile:
            self._last_decile = decile
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.tty:
            print("\r" + " " * 72 + "\r", end="", file=self.stream, flush=True)


@dataclass
class Outputs:
    """The files of one ``facecap process`` run in ``out``: CSV per stage, the stage topics
    as a bag, the rerun recording. Opened by :meth:`open`, one :meth:`write` per frame."""

    out: Path
    session: Session
    bag: bool = True
    rrd: bool = True
    _closers: list = field(default_factory=list)

    def open(self) -> "Outputs":
        s = self.session
        self.markers_2d = self._keep(Markers2DWriter(self.out / "markers_2d.csv",
                                                     s.marker_names))
        self._bag = None
        if self.bag:
            from facecap_common.bag import BagWriter
            from facecap_common.bag.session import attach_session
            self._bag = self._keep(BagWriter(self.out / "capture.mcap"))
            # the bag is self-contained: facecap export / process / frame_source read its session
            attach_session(self._bag, s.to_dict())
        self._rrd = None
        if self.rrd:
            from .rerun_log import RerunLog
            # offline: every per-frame row is sent as columns (send_columns), not logged one by one
            self._rrd = self._keep(RerunLog(s, save=self.out / "facecap.rrd", columns=True))
        return self

    def _keep(self, closable):
        self._closers.append(closable)
        return closable

    def write_tracking(self, image: np.ndarray, m: Markers2D) -> None:
        """One tracked frame: its CSV rows, its image and markers in the bag and recording."""
        self.markers_2d.write(m)
        if self._bag is None and self._rrd is None:
            return
        from facecap_common.wire.image import encode_image
        jpeg = encode_image(image, "jpeg", IMAGE_JPEG_QUALITY)   # once, for bag and recording
        if self._bag is not None:
            self._write_bag(jpeg, m)
        if self._rrd is not None:
            self._rrd.set_frame(m.frame, m.stamp_ns)
            self._rrd.log_image(jpeg=jpeg)
            self._rrd.log_markers_2d(m)

    def _write_bag(self, jpeg: bytes, m: Markers2D) -> None:
        from facecap_common.wire.camera_info import camera_info_to_msg
        from facecap_common.wire.header import header
        from facecap_common.wire.image import compressed_to_msg
        from facecap_common.wire.markers import markers_2d_to_msg

        s = self.session
        t, frame_id = m.stamp_ns, s.camera_frame_id
        self._record(topics.IMAGE_COMPRESSED, compressed_to_msg(jpeg, header(t, frame_id)), t,
                     qos.IMAGE_QOS)
        self._record(topics.CAMERA_INFO, camera_info_to_msg(s.camera, header(t, frame_id)), t,
                     qos.LATCHED_QOS)
        self._record(topics.MARKERS_2D, markers_2d_to_msg(m, frame_id), t)

    def _record(self, topic: str, msg, stamp: int, offered=qos.DATA_QOS) -> None:
        """One message of ``topic`` (relative, in the /facecap namespace) into capture.mcap,
        logged at its stamp, with the QoS the live node offers."""
        self._bag.write(f"{topics.NAMESPACE}/{topic}", msg, stamp, stamp, offered)

    def write_reconstruction(self, results: list, mirrors) -> None:
        """The reconstruction stage (section 4) of every frame: 3D markers, head pose and
        facial motion into the bag and the recording; the mirror planes once (latched)."""
        if self._bag is None and self._rrd is None:
            return
        from facecap_common.wire.header import header
        from facecap_common.wire.markers import facial_motion_to_msg, markers_3d_stage_to_msg
        from facecap_common.wire.mirrors import mirrors_to_msg
        from facecap_common.wire.pose import pose_to_msg

        cam, head = self.session.camera_frame_id, topics.HEAD_FRAME
        valid = [r.markers_3d.xyz_m for r in results if r.markers_3d.valid.any()]
        centre = np.nanmean(valid[0], axis=0) if valid else np.array([0.0, 0.0, 0.5])
        if self._bag is not None and mirrors and results:
            self._record(topics.MIRRORS, mirrors_to_msg(mirrors, header(results[0].stamp_ns,
                                                                        cam), centre),
                         results[0].stamp_ns, qos.LATCHED_QOS)
        if self._rrd is not None and mirrors:
            self._rrd.log_mirrors(mirrors, centre)
        for r in results:
            t, pose = r.stamp_ns, r.head_pose
            if self._bag is not None:
                self._record(topics.MARKERS_3D, markers_3d_stage_to_msg(r.markers_3d, cam), t)
                if pose is not None:
                    self._record(topics.HEAD_POSE, pose_to_msg(pose.R, pose.t_m,
                                                               header(t, cam)), t)
                if r.facial_motion is not None:
                    self._record(topics.FACIAL_MOTION,
                                 facial_motion_to_msg(r.facial_motion, head), t)
            if self._rrd is not None:
                self._rrd.set_frame(r.frame, t)
                self._rrd.log_markers_3d(r.markers_3d.xyz_m)
                if pose is not None and np.isfinite(pose.R).all():
                    self._rrd.log_head_pose(pose.R, pose.t_m)

    def write_face(self, mesh, blendshapes, model) -> None:
        """One animated frame: the face mesh (head frame) and the ARKit weights into the bag,
        the mesh and a few weights into the recording."""
        t = mesh.stamp_ns
        if self._bag is not None:
            # face_mesh (the TRIANGLE_LIST Marker) is left out: it is the vertices expanded by
            # the model's fixed triangles, ~1.2 MB a frame; the vertices and face.glb hold it all
            from facecap_common.wire.blendshapes import blendshapes_to_msg
            from facecap_common.wire.mesh import vertices_to_cloud
            self._record(topics.FACE_MESH_VERTICES,
                         vertices_to_cloud(mesh.vertices_m, t, topics.HEAD_FRAME), t)
            self._record(topics.BLENDSHAPES, blendshapes_to_msg(blendshapes), t)
        if self._rrd is not None:
            self._rrd.set_frame(mesh.frame, t)
            self._rrd.log_face_mesh(mesh.vertices_m, model.triangles)
            self._rrd.log_blendshapes(blendshapes)

    def close(self) -> None:
        for c in reversed(self._closers):
            c.close()
        self._closers.clear()


def output_names(bag: bool = True, rrd: bool = True) -> list[str]:
    """The files a run writes into its output folder."""
    return list(TRACKING_FILES) + list(RECONSTRUCTION_FILES) + list(ANIMATION_FILES) + \
        list(EXPORT_FILES) + ["report.json"] + \
        (["capture.mcap"] if bag else []) + (["facecap.rrd"] if rrd else [])


def process_capture(input_uri, session: Session, out, *, start_frame: int = 0,
                    max_frames: int = 0, bag: bool = True, rrd: bool = True,
                    progress: bool = True, corrections=None,
                    startup_s: float | None = None) -> dict:
    """Run every stage over the frames of ``input_uri`` and write the files into ``out``
    (which must exist); returns the report (also written to ``out/report.json``).
    ``corrections``: a corrections file (:mod:`facecap_tracker.corrections`) applied in the
    tracking pass. ``startup_s``: what the process spent before this call (imports, the
    session), counted in the report's ``timing`` as a fixed cost."""
    from facecap_tracker.corrections import Corrections, load_corrections

    clock = StageClock()
    out = Path(out)
    with clock.once("tracking", "open"):
        src = open_source(input_uri, start_frame=start_frame)
    fixes = Corrections.empty()
    if corrections is not None:
        count = src.frame_count
        try:
            fixes = load_corrections(corrections, session, None if count is None
                                     else max(0, count - start_frame))
        except FacecapError:
            src.close()
            raise
    with clock.once("outputs", "open"):
        outputs = Outputs(out, session, bag=bag, rrd=rrd).open()
    report: dict = {}
    frames_2d: list[Markers2D] = []
    try:
        with src:
            report, frames_2d = _tracking_pass(src, session, outputs, max_frames, progress,
                                               fixes, clock)
        report.update({"input": str(input_uri), "session": str(session.path or session.name),
                       "start_frame": int(start_frame), "outputs": output_names(bag, rrd)})
        if corrections is not None:
            report["corrections"] = {"file": str(Path(corrections).resolve()),
                                     "entries": len(fixes),
                                     "applied": int((fixes.frame < len(frames_2d)).sum())}
        truth = _truth_markers_2d(input_uri, len(session.markers))
        if truth is not None:
            report["tracking_accuracy"] = tracking_accuracy(frames_2d, truth)
        try:
            frames_3d = _reconstruction_pass(session, frames_2d, outputs, report, clock)
            report["animation"] = _animation_pass(session, frames_3d, outputs, clock)
        except FacecapError as e:
            # the files of the stages before stay; the report says where the run stopped
            report["failed"] = str(e)
            raise StageError(str(e)) from None
    finally:
        with clock.once("outputs", "close"):
            outputs.close()
        if frames_2d:
            from .verbs.export import rate_of
            rate = src.fps or rate_of(np.array([m.stamp_ns for m in frames_2d], np.int64))
            report["timing"] = clock.report(len(frames_2d), rate, startup_s)
        (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


class StageError(FacecapError):
    """A later stage failed after the earlier ones wrote their files (exit 1, not 2)."""


def _reconstruction_pass(session: Session, frames_2d: list[Markers2D], outputs: Outputs,
                         report: dict, clock: StageClock | None = None) -> list:
    """Paper section 4 over the tracked frames (the geometry stage's own offline driver writes
    its files); the 3D results also go to the bag and the recording."""
    clock = clock if clock is not None else StageClock()
    t0 = time.monotonic()
    reconstruction = write_reconstruction(session, frames_2d, outputs.out, force=True)
    frames_3d = reconstruction.pop("results")
    spent = reconstruction.pop("timing")
    clock.fixed["reconstruction", "planes"] += spent["planes_s"]
    clock.per_frame["reconstruction", "core"] += spent["reconstruct_s"] - spent["planes_s"]
    clock.per_frame["reconstruction", "write"] += spent["write_s"]
    reconstruction["elapsed_s"] = round(time.monotonic() - t0, 2)
    report["reconstruction"] = reconstruction
    with clock.frame("reconstruction", "write"):
        outputs.write_reconstruction(frames_3d, frames_3d[-1].mirrors if frames_3d else ())
    if frames_3d:
        from .exports import write_c3d
        from .verbs.export import rate_of
        with clock.once("reconstruction", "c3d"):
            stamps = np.array([r.stamp_ns for r in frames_3d], np.int64)
            report["c3d"] = write_c3d(outputs.out / "markers.c3d",
                                      np.array([r.markers_3d.xyz_m for r in frames_3d]),
                                      session.marker_names, rate_of(stamps))
    return frames_3d


def _tracking_pass(src, session: Session, outputs: Outputs, max_frames: int,
                   progress: bool, corrections=None, clock: StageClock | None = None
                   ) -> tuple[dict, list[Markers2D]]:
    """Paper section 3 over every frame of ``src``: the tracker core, one frame at a time;
    the user's ``corrections`` re-place markers from their frames on."""
    from facecap_tracker.corrections import (Corrections, CorrectionSchedule,
                                             session_with_first_frame)

    clock = clock if clock is not None else StageClock()
    corrections = corrections if corrections is not None else Corrections.empty()
    schedule = CorrectionSchedule(corrections)
    total = src.frame_count
    if total is not None:
        total = max(0, total - src.start_frame)
        if max_frames:
            total = min(total, max_frames)
    # a run from another frame than the one the session's positions were clicked on finds the
    # session's layout again in its first frame (tracker.initialise: auto)
    with clock.once("tracking", "setup"):
        tracker = MarkerTracker(session_with_first_frame(session, corrections),
                                at_reference=src.start_frame == session.source.start_frame)
    bar = Progress(total, "facecap process: tracking") if progress else None
    frames: list[Markers2D] = []
    t_core, t_start = 0.0, time.monotonic()
    frame_iter = iter(src)
    while not (max_frames and len(frames) >= max_frames):
        with clock.frame("tracking", "read"):
            frame = next(frame_iter, None)
        if frame is None:
            break
        stamp = frame.stamp_ns if frame.stamp_ns is not None else \
            _nominal_stamp(frame.index, src.fps)
        t0 = time.perf_counter()
        schedule.apply(tracker, len(frames))
        m = tracker.update(frame.image, stamp)
        t_core += time.perf_counter() - t0
        with clock.frame("tracking", "write"):
            outputs.write_tracking(frame.image, m)
        frames.append(m)
        if bar is not None:
            bar.update(len(frames))
    clock.per_frame["tracking", "core"] += t_core
    if bar is not None:
        bar.close()
    if not frames:
        raise FacecapError(f"{src.name}: no frames to process")
    report = tracking_report(frames, session, src.fps)
    report["epipolar_not_checked"] = list(tracker.epipolar.skipped.values())
    report.update({"frames": len(frames), "elapsed_s": round(time.monotonic() - t_start, 2),
                   "core_ms_per_frame": round(1000 * t_core / len(frames), 3)})
    return report, frames


def _animation_pass(session: Session, frames_3d: list, outputs: Outputs,
                    clock: StageClock | None = None) -> dict:
    """Paper section 5 and the blendshapes over every frame with facial motion: the face stage
    core per frame, then ``face.glb`` and ``blendshapes.csv``."""
    clock = clock if clock is not None else StageClock()
    t0 = time.monotonic()
    motions = [r.facial_motion for r in frames_3d if r.facial_motion is not None]
    if not motions:
        return {"frames": 0, "note": "no facial motion (no head pose): nothing to animate"}
    with clock.once("animation", "model"):
        from facecap_animator.arkit import ARKIT_NAMES
        from facecap_animator.export_gltf import export_glb
        from facecap_animator.face_stage import FaceStage
        stage = FaceStage(session)
    with clock.once("animation", "attach"):
        stage.start(motions[0])
    meshes, weights = [], []
    with BlendshapesWriter(outputs.out / "blendshapes.csv", ARKIT_NAMES) as csv_b:
        for motion in motions:
            with clock.frame("animation", "core"):
                mesh, b = stage.update(motion)
            with clock.frame("animation", "write"):
                csv_b.write(motion.frame, motion.stamp_ns, b.weights)
                outputs.write_face(mesh, b, stage.model)
            meshes.append(mesh.vertices_m)
            weights.append(b.weights)
    with clock.once("animation", "glb"):
        glb = export_glb(outputs.out / "face.glb", stage.model, np.array(meshes),
                         [m.stamp_ns for m in motions])
    w = np.array(weights)
    return {"frames": len(motions), "markers_attached": int(stage.attachment.attached.sum()),
            "glb": {k: glb[k] for k in ("frames", "morph_targets", "max_error_m", "bytes")
                    if k in glb},
            "blendshapes_peak": {n: round(float(v), 3) for n, v in
                                 zip(ARKIT_NAMES, w.max(axis=0)) if v >= BLENDSHAPE_REPORTED},
            "elapsed_s": round(time.monotonic() - t0, 2)}


def _nominal_stamp(index: int, fps: float | None) -> int:
    """A stamp for a source without one (video, folder): frame index at the nominal rate."""
    return int(round(index * 1e9 / (fps or 30.0)))


def tracking_report(results: list[Markers2D], session: Session, fps: float | None) -> dict:
    """Per view: marker tracks placed, measured / predicted share, tracks lost by the end."""
    status = np.stack([m.status for m in results])          # (F, V, N)
    placed = np.isfinite(session.initial_positions()[..., 0])  # (V, N)
    views = {}
    for v, name in enumerate(VIEWS):
        if not placed[v].any():
            continue
        s = status[:, v, placed[v]]
        views[name] = {"tracks": int(placed[v].sum()),
                       "measured_share": round(float((s == 0).mean()), 4),
                       "predicted_share": round(float((s == 1).mean()), 4),
                       "lost_at_end": int((s[-1] == 2).sum())}
    return {"fps": fps, "views": views}


def _truth_markers_2d(input_uri, n_markers: int) -> dict[int, Markers2D] | None:
    """The ground truth markers_2d of a rig bag by stamp, or None for any other input."""
    path = Path(str(input_uri))
    if path.suffix.lower() != ".mcap" or not path.is_file():
        return None
    from facecap_common.bag import BagReader
    from facecap_common.wire.markers import markers_2d_from_msg

    reader = BagReader(path)
    if GT_MARKERS_2D_TOPIC not in reader.topics():
        return None
    truth = {}
    for _, msg, _, _ in reader.messages(topics=[GT_MARKERS_2D_TOPIC]):
        m = markers_2d_from_msg(msg, n_markers)
        truth[m.stamp_ns] = m
    return truth


def tracking_accuracy(results: list[Markers2D], truth: dict[int, Markers2D]) -> dict:
    """Measured positions against the ground truth of the same stamp: RMS, p99, max, gross
    errors and coverage (measured share of the visible marker-views)."""
    errors, visible, measured = [], 0, 0
    for m in results:
        t = truth.get(m.stamp_ns)
        if t is None:
            continue
        vis = t.measured                                   # truth: MEASURED where visible
        ok = vis & m.measured
        visible += int(vis.sum())
        measured += int(ok.sum())
        errors.append(np.linalg.norm(m.uv[ok] - t.uv[ok], axis=1))
    if not errors:
        return {"frames_matched": 0}
    e = np.concatenate(errors)
    return {"frames_matched": len(errors), "rms_px": round(float(np.sqrt(np.mean(e ** 2))), 4),
            "p99_px": round(float(np.percentile(e, 99)), 4), "max_px": round(float(e.max()), 4),
            "gross_share": round(float(np.mean(e > GROSS_ERROR_PX)), 5),
            "coverage": round(measured / visible, 4) if visible else None}
