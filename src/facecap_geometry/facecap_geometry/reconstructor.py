"""The reconstructor stage core: ``Markers2D`` -> 3D markers, head pose, facial motion (paper
section 4). No rclpy: the ``reconstructor`` node and ``facecap reconstruct`` / ``facecap
process`` drive this same object.

Per frame (``update``): measured 2D positions are undistorted, then

- ``method: refined`` (default): each marker is triangulated across every view that sees it,
  minimising its reprojection error with the planes fixed (:mod:`.triangulate`);
- ``method: linear``: the paper's eqs. 14-15 per front/mirror pair, fused over the mirrors
  (:mod:`.planes`).

A point whose RMS reprojection residual exceeds ``max_residual_px`` is dropped (``rejected``); a
marker seen in one view only gets no point (``single_view``). Then the head pose (Arun, section
4.2) and the facial motion in the head frame (:mod:`.head_pose`). Only MEASURED positions are
used: a PREDICTED one is the tracker's guess during an occlusion.

The head frame (section 4.2's neutral frame): this take's ``neutral_frame``, or a previous
run's taken over from ``head_frame_file`` (:mod:`.head_frame_file`: the same neutral face for
several takes, or for a node restarted mid-take).

Mirror planes: loaded from ``mirrors_file`` when the session names one, otherwise estimated from
the calibration window, the first ``plane_frames`` frames (the linear estimate, then for
``refined`` the bundle adjustment of :mod:`.bundle`). Streaming and offline, one design: until
the planes (and the neutral frame) are known, ``update`` returns a ``pending``
:class:`Reconstruction` and keeps the frame; when they become known the kept frames are
reconstructed and handed out by :meth:`Reconstructor.drain` (in frame order, with their own
stamps). :meth:`finish` ends a run: it estimates the planes from the frames seen if fewer than
``plane_frames`` came, and returns what was still kept. A node publishes ``drain()`` after each
``update``; the offline driver :func:`reconstruct_frames` collects everything in frame order.

``progressive`` (the node: live output cannot wait for the whole window): the first planes come
from ``first_plane_frames`` frames, and are estimated again on every frame kept so far at twice
as many, and so on, until the window is full; after each new estimate the head stage is given
the earlier frames again on the new planes (:meth:`_rebase_head`), so that from the full window
on the output is the offline run's. Offline every frame of a take gets the
window's planes. The window is long because the ruler fixes the scale d, and one frame's
ruler is measured to ~1 %: docs/geometry.md, "The calibration window".
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from facecap_common.camera import CameraIntrinsics
from facecap_common.errors import FacecapError
from facecap_common.session import VIEWS, ReconstructionConfig, Session
from facecap_common.stages import Markers2D, Markers3D, MarkerStatus, Mirror, Reconstruction

from .bundle import bundle_adjust
from .head_frame_file import load_head_frame
from .head_pose import HeadMotion, RigidViews
from .mirror import MirrorPlane
from .mirrors_file import load_mirrors
from .planes import PlaneEstimationError, Ruler3D, estimate_planes_linear, linear_frame
from .projection import project_views, undistort_normalised, view_transforms
from .triangulate import triangulate


class ReconstructionInputError(FacecapError):
    """A Markers2D that does not fit the session (wrong number of views or markers)."""


@dataclass
class PlaneReport:
    """How the planes came about: method (linear / refined / file), frames used, per mirror the
    correspondences, and the bundle adjustment's residuals before / after (px)."""

    method: str
    frames: int
    correspondences: dict
    rms_before_px: list | None = None
    rms_after_px: list | None = None
    message: str = ""
    elapsed_s: float = 0.0            # wall time of the estimate (facecap process timing)


class Reconstructor:
    """One capture's reconstruction; ``update(markers_2d) -> Reconstruction`` per frame."""

    def __init__(self, session: Session, camera: CameraIntrinsics | None = None,
                 config: ReconstructionConfig | None = None, *, progressive: bool = False,
                 resume_pose: bool = False):
        self.session = session
        self.progressive = progressive
        self.camera = camera or session.camera
        self.cfg = config or session.reconstruction
        self.n_markers = len(session.markers)
        self.view_names = VIEWS
        self.rulers = [Ruler3D(session.marker_index(r.markers[0]),
                               session.marker_index(r.markers[1]), r.length_mm / 1000.0)
                       for r in session.rulers]
        self.head = self._head_motion()
        self._view_mask = np.array([v in session.views for v in VIEWS])[:, None]   # (V, 1)
        self.planes: tuple | None = None          # MirrorPlane per mirror view (None: absent)
        self.mirrors: tuple = ()                  # stages.Mirror of the planes in use
        self.report: PlaneReport | None = None
        self._calib: list[Markers2D] = []
        self._pending: list[Markers2D] = []
        self._waiting_head: list[tuple[Reconstruction, Markers2D]] = []   # and their input
        self._late: list[Reconstruction] = []
        self._next_estimate = 0                   # progressive: window size of the next one
        if self.cfg.mirrors_file:
            self._use_mirrors(load_mirrors(session.resolve(self.cfg.mirrors_file)), "file")
        #: a head frame taken over (``head_frame_file``): kept through every plane estimate
        self.given_head_frame = None
        if self.cfg.head_frame_file:
            self.given_head_frame = load_head_frame(session.resolve(self.cfg.head_frame_file),
                                                    session)
            # the file's last pose is where this take's head was only when the file is this
            # take's (``resume_pose``: a node's hand-over folder); another take starts at the
            # neutral pose
            self.head.resume(self.given_head_frame, last_pose=resume_pose)

    # -- the stage ---------------------------------------------------------------------------
    def update(self, m: Markers2D) -> Reconstruction:
        """Reconstruct one frame (or keep it until the planes are known: ``pending``)."""
        self._check(m)
        done = []
        if self.planes is None:
            self._pending.append(m)
            if len(self._calib) < self.cfg.plane_frames:
                self._calib.append(m)
            if len(self._calib) >= self.first_window:
                try:
                    self.estimate_planes()
                except PlaneEstimationError:
                    self._calib, self._pending = [], []     # a live caller tries the next ones
                    raise
                done = self._flush_pending()
        else:
            if self.calibrating:
                self._calib.append(m)
                if len(self._calib) >= self._next_estimate:
                    self._reestimate()
            done = self._head_stage(self._reconstruct_3d(m), m)
        mine = [r for r in done if r.frame == m.frame and r.stamp_ns == m.stamp_ns]
        self._late.extend(r for r in done if not (r.frame == m.frame
                                                   and r.stamp_ns == m.stamp_ns))
        return mine[-1] if mine else self._pending_result(m)

    @property
    def waiting_for_neutral(self) -> int:
        """Frames reconstructed but kept because no neutral frame (at least three rigid markers
        in 3D, section 4.2) has been seen yet."""
        return len(self._waiting_head)

    def drain(self) -> list[Reconstruction]:
        """Frames completed late (kept while the planes or the neutral frame were unknown)."""
        out, self._late = self._late, []
        return out

    def finish(self) -> list[Reconstruction]:
        """End of input: estimate the planes from what came if needed, and return every frame
        still kept (frames never given a head frame keep ``head_pose`` None)."""
        if self.planes is None and self._calib:
            self.estimate_planes()
        out = self.drain()
        if self.planes is not None:
            out += self._flush_pending()
        out += [replace(r, pending=False) for r, _ in self._waiting_head]
        self._waiting_head = []
        return out

    # -- planes ------------------------------------------------------------------------------
    @property
    def calibrating(self) -> bool:
        """Progressive: planes in use, estimated on fewer frames than the window holds."""
        return self._next_estimate > 0

    @property
    def first_window(self) -> int:
        """Frames the first plane estimate waits for."""
        window = max(1, self.cfg.plane_frames)
        first = self.cfg.first_plane_frames
        return max(1, min(first, window)) if self.progressive and first > 0 else window

    @property
    def estimates_next(self) -> int:
        """The frames the next :meth:`update` estimates the mirror planes on (0: it does not):
        the first window, or a progressive re-estimate, filled by that update's frame."""
        if self.planes is None:
            n = min(len(self._calib) + 1, max(1, self.cfg.plane_frames))
            return n if n >= self.first_window else 0
        if self.calibrating and len(self._calib) + 1 >= self._next_estimate:
            return len(self._calib) + 1
        return 0

    def _reestimate(self) -> None:
        """Progressive: the planes again, on every frame kept so far (this one the last); the
        head frame re-referenced on them. A failed estimate keeps the planes in use."""
        earlier = self._calib[:-1]
        try:
            self.estimate_planes()
        except PlaneEstimationError:
            self._schedule(len(self._calib))
            return
        self._rebase_head(earlier)

    def _schedule(self, frames: int) -> None:
        """After an estimate on ``frames`` frames: progressive, keep the frames and estimate
        again at twice as many (at most the window); otherwise, or with the window full, done."""
        window = max(1, self.cfg.plane_frames)
        if self.progressive and frames < window:
            self._next_estimate = min(2 * frames, window)
        else:
            self._next_estimate, self._calib = 0, []

    def _rebase_head(self, earlier: list[Markers2D]) -> None:
        """The head frame on new planes: a new :class:`HeadMotion` given the ``earlier`` frames
        (every frame so far: the plane frames) again, reconstructed with them, so that its
        neutral frame, reference shape and markers that joined later are what an offline run
        with these planes has (section 4.2: the head frame is the neutral frame's rigid
        centroid, which moves with the planes' scale). Only the state: those frames were handed
        out already. Frames still waiting for a neutral frame are reconstructed again. A head
        frame taken over from a file stays (it was measured on other planes: a new one on
        these would not be the neutral face the file is for); the pose goes on from the last."""
        if self.given_head_frame is not None:
            return
        self.head = self._head_motion()
        if self._waiting_head:             # no neutral frame yet: nothing to replay
            self._waiting_head = [(self._reconstruct_3d(m), m) for _, m in self._waiting_head]
            return
        for m in earlier:
            self.head.update(self._reconstruct_3d(m).markers_3d, self._rigid_views(m))

    def _head_motion(self) -> HeadMotion:
        return HeadMotion(self.session.rigid_indices(), self.n_markers, self.cfg.neutral_frame,
                          self.cfg.rigid_weights, refine=self.cfg.refine_reference,
                          outlier_m=self.cfg.rigid_outlier_mm / 1000.0,
                          images_pose=self.cfg.images_pose,
                          reproject=self.cfg.rigid_reprojection)

    def estimate_planes(self) -> None:
        """Estimate the planes from the kept plane frames (linear, then refined if asked)."""
        t0 = time.perf_counter()
        frames = self._calib
        uv = np.stack([self._plane_uv(m) for m in frames])           # (F, V, N, 2)
        xy = undistort_normalised(uv, self.camera)
        est = estimate_planes_linear(xy, self.rulers, self.view_names)
        planes = est.planes
        counts = {VIEWS[k + 1]: n for k, n in enumerate(est.n_points) if n}
        report = PlaneReport("linear", len(frames), counts)
        if self.cfg.method == "refined":
            A, b = view_transforms(planes)
            X0 = np.stack([triangulate(xy[f], A, b, self._focal()).X for f in range(len(xy))])
            ba = bundle_adjust(uv, self.camera, planes, X0, self.rulers,
                               refine_intrinsics=self.cfg.refine_intrinsics)
            planes, self.camera = ba.planes, ba.camera
            report = PlaneReport("refined", len(frames), counts,
                                 [_round(v) for v in ba.rms_before_px],
                                 [_round(v) for v in ba.rms_after_px], ba.message)
        residual = self._view_residuals(planes, frames)
        mirrors = tuple(Mirror(VIEWS[k + 1], p.u, p.d, residual[k + 1])
                        for k, p in enumerate(planes) if p is not None)
        report.elapsed_s = time.perf_counter() - t0
        self.report = report
        self._use_mirrors(mirrors, report.method)
        self._schedule(len(frames))

    def _use_mirrors(self, mirrors, method: str) -> None:
        planes = [None] * (len(VIEWS) - 1)
        for m in mirrors:
            planes[VIEWS.index(m.view) - 1] = MirrorPlane(m.u, m.d_m)
        self.planes = tuple(planes)
        self.mirrors = tuple(mirrors)
        self._A, self._b = view_transforms(self.planes)
        if self.report is None:
            self.report = PlaneReport(method, 0, {})

    def _view_residuals(self, planes, frames) -> np.ndarray:
        """(V,) RMS reprojection residual (px) per view over ``frames`` with ``planes``."""
        A, b = view_transforms(planes)
        sq, count = np.zeros(len(VIEWS)), np.zeros(len(VIEWS))
        for m in frames:
            xy = undistort_normalised(self._measured_uv(m), self.camera)
            tri = triangulate(xy, A, b, self._focal())
            ok = np.isfinite(tri.X).all(1)
            r = project_views(tri.X[ok], A, b) - xy[:, ok]
            e2 = np.where(tri.used[:, ok], (r * r).sum(-1), 0.0)
            sq += e2.sum(1)
            count += tri.used[:, ok].sum(1)
        with np.errstate(invalid="ignore"):
            return self._focal() * np.sqrt(sq / count)

    # -- per frame ---------------------------------------------------------------------------
    def _reconstruct_3d(self, m: Markers2D) -> Reconstruction:
        xy = undistort_normalised(self._measured_uv(m), self.camera)
        if self.cfg.method == "linear":
            seen = np.isfinite(xy).all(-1) & np.isfinite(self._A).all((1, 2))[:, None]
            n_views = seen.sum(0)
            X = linear_frame(self.planes, xy)
            ok = np.isfinite(X).all(1)
            used = seen & ok[None]
            residual = np.full(self.n_markers, np.nan)
            if ok.any():
                r = project_views(X[ok], self._A, self._b) - xy[:, ok]
                e2 = np.where(used[:, ok], (r * r).sum(-1), 0.0)
                residual[ok] = self._focal() * np.sqrt(e2.sum(0) / used[:, ok].sum(0))
            bits = (used.astype(np.uint16) << np.arange(len(used))[:, None]).sum(0)
            views_used = bits.astype(np.uint8)
        else:
            tri = triangulate(xy, self._A, self._b, self._focal())
            X, residual, views_used, n_views = tri.X, tri.residual_px, tri.views_used, \
                tri.n_views
        rejected = residual > self.cfg.max_residual_px        # NaN compares False
        if rejected.any():
            X = np.where(rejected[:, None], np.nan, X)
            residual = np.where(rejected, np.nan, residual)
            views_used = np.where(rejected, 0, views_used).astype(np.uint8)
        m3 = Markers3D(m.frame, m.stamp_ns, X, residual, views_used)
        return Reconstruction(m3, None, None, self.mirrors, rejected, n_views == 1,
                              pending=True)

    def _head_stage(self, r: Reconstruction, m: Markers2D) -> list[Reconstruction]:
        """Head pose and facial motion of r (reconstructed from ``m``), and of frames kept for
        the neutral frame."""
        if not self.head.try_reference(r.markers_3d):
            self._waiting_head.append((r, m))
            return []
        out = []
        for w, wm in self._waiting_head + [(r, m)]:
            pose, motion = self.head.update(w.markers_3d, self._rigid_views(wm))
            out.append(replace(w, head_pose=pose, facial_motion=motion, pending=False))
        self._waiting_head = []
        return out

    def _flush_pending(self) -> list[Reconstruction]:
        out = []
        for m in self._pending:
            out += self._head_stage(self._reconstruct_3d(m), m)
        self._pending = []
        return out

    def _rigid_views(self, m: Markers2D) -> RigidViews | None:
        """The rigid markers' images in ``m`` for the head pose's refinement on them
        (``rigid_reprojection``) and the pose from them alone (``images_pose``); the residual
        limit is ``max_residual_px``."""
        if not (self.cfg.rigid_reprojection or self.cfg.images_pose):
            return None
        rigid = self.head.rigid
        xy = undistort_normalised(self._measured_uv(m)[:, rigid], self.camera)
        focal = self._focal()
        return RigidViews(xy, self._A, self._b, self.cfg.max_residual_px / focal, 1.0 / focal)

    def _pending_result(self, m: Markers2D) -> Reconstruction:
        nan = np.full((self.n_markers, 3), np.nan)
        m3 = Markers3D(m.frame, m.stamp_ns, nan, np.full(self.n_markers, np.nan),
                       np.zeros(self.n_markers, np.uint8))
        return Reconstruction(m3, None, None, self.mirrors, pending=True)

    # -- helpers -----------------------------------------------------------------------------
    def _check(self, m: Markers2D) -> None:
        shape = np.shape(m.uv)
        if shape != (len(VIEWS), self.n_markers, 2) or np.shape(m.status) != shape[:2]:
            raise ReconstructionInputError(
                f"markers_2d frame {m.frame}: {shape[:2] if len(shape) == 3 else shape} "
                f"(views, markers), the session has ({len(VIEWS)}, {self.n_markers})")

    def _measured_uv(self, m: Markers2D) -> np.ndarray:
        """(V, N, 2) raw pixels of MEASURED positions in views the session has, NaN elsewhere."""
        keep = (m.status == MarkerStatus.MEASURED) & self._view_mask
        return np.where(keep[..., None], m.uv, np.nan)

    def _plane_uv(self, m: Markers2D) -> np.ndarray:
        """:meth:`_measured_uv` for the plane estimate: without the positions measured with no
        eq. 3 cost (NaN), which the tracker's line search reports (docs/tracking.md): it
        accepted them for lying on the epipolar lines of its own mirror normals, so they are
        no evidence of the planes (with them the sample's 3D RMS is 0.57 mm, without 0.46).
        A frame in which no position has a cost (2D tracks from another tool) is used whole."""
        uv = self._measured_uv(m)
        has_cost = np.isfinite(np.asarray(m.cost, float))
        if not (has_cost & np.isfinite(uv[..., 0])).any():
            return uv
        return np.where(has_cost[..., None], uv, np.nan)

    def _focal(self) -> float:
        return float(0.5 * (self.camera.K[0, 0] + self.camera.K[1, 1]))


def _round(v: float) -> float | None:
    return None if not np.isfinite(v) else round(float(v), 4)


def reconstruct_frames(session: Session, frames, camera: CameraIntrinsics | None = None,
                       config: ReconstructionConfig | None = None
                       ) -> tuple[list[Reconstruction], Reconstructor]:
    """The stage over a whole capture (offline): every frame's :class:`Reconstruction` in frame
    order, and the reconstructor (its ``mirrors`` and ``report``)."""
    rec = Reconstructor(session, camera, config)
    out = []
    for m in frames:
        r = rec.update(m)
        if not r.pending:
            out.append(r)
        out += rec.drain()
    out += rec.finish()
    out.sort(key=lambda r: r.frame)
    return out, rec


__all__ = ["Reconstructor", "reconstruct_frames", "ReconstructionInputError",
           "PlaneEstimationError", "PlaneReport"]
