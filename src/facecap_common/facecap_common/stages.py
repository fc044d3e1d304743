"""Stage results: the plain data that flows between facecap's stage cores (no rclpy here).

Every stage core is one stateful object with an ``update(...)`` method that returns one of these
(DESIGN.md, "one core, two drivers"): the ROS nodes convert them to and from messages in
:mod:`facecap_common.wire` only, the offline pipeline writes them to the CSV files of
:mod:`facecap_common.csvfiles`. Conventions, as aniposelib's:

- arrays are indexed ``[view, marker]`` (views in :data:`VIEWS` order) or ``[marker]``, markers
  in the session file's order;
- a missing value is NaN; *why* it is missing is the :class:`MarkerStatus`;
- lengths are metres (REP 103), pixels are raw (distorted) image pixels with the origin at the
  centre of the top-left pixel (OpenCV).
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from .session import VIEWS

__all__ = ["VIEWS", "MarkerStatus", "Markers2D", "Markers3D", "HeadPose", "FacialMotion",
           "Blendshapes", "FaceMesh", "Mirror", "Reconstruction"]


class MarkerStatus(IntEnum):
    """Why a marker has (or has no) position in a view (paper section 3.2)."""

    MEASURED = 0   #: found in its search window; the Kalman-filtered position
    PREDICTED = 1  #: occluded or unreliable this frame: the prediction (neighbour motion)
    LOST = 2       #: not tracked in this view (predicted too long, never placed, left the view)


@dataclass(frozen=True)
class Markers2D:
    """2D marker positions of one frame in every view (the tracker's output, paper section 3).

    uv (V, N, 2) raw pixels, NaN where LOST; status (V, N) uint8 :class:`MarkerStatus`;
    cost (V, N) the RGB correlation cost of the measurement (eq. 3, NaN unless MEASURED, and
    NaN on a MEASURED marker found with no template match: the tracker's line search, whose
    dots the mirror-plane estimate leaves out); sigma_px (V, N) the measurement standard
    deviation sqrt(sigma_base^2 + alpha * cost) (NaN unless MEASURED).
    """

    frame: int
    stamp_ns: int
    uv: np.ndarray
    status: np.ndarray
    cost: np.ndarray
    sigma_px: np.ndarray

    @property
    def n_views(self) -> int:
        return self.uv.shape[0]

    @property
    def n_markers(self) -> int:
        return self.uv.shape[1]

    @property
    def measured(self) -> np.ndarray:
        """(V, N) bool: MEASURED this frame."""
        return self.status == MarkerStatus.MEASURED

    @property
    def tracked(self) -> np.ndarray:
        """(V, N) bool: has a position (MEASURED or PREDICTED)."""
        return self.status != MarkerStatus.LOST

    @classmethod
    def empty(cls, n_markers: int, frame: int = 0, stamp_ns: int = 0,
              n_views: int = len(VIEWS)) -> "Markers2D":
        """Every marker LOST in every view."""
        shape = (n_views, n_markers)
        nan = np.full(shape, np.nan)
        return cls(frame, stamp_ns, np.full(shape + (2,), np.nan),
                   np.full(shape, MarkerStatus.LOST, np.uint8), nan, nan.copy())

    @classmethod
    def from_truth(cls, uv: np.ndarray, visible: np.ndarray, frame: int = 0,
                   stamp_ns: int = 0) -> "Markers2D":
        """Ground truth as a measurement: MEASURED where ``visible`` (V, N), cost and sigma 0."""
        visible = np.asarray(visible, bool)
        uv = np.where(visible[..., None], np.asarray(uv, float), np.nan)
        status = np.where(visible, MarkerStatus.MEASURED, MarkerStatus.LOST).astype(np.uint8)
        zero = np.where(visible, 0.0, np.nan)
        return cls(frame, stamp_ns, uv, status, zero, zero.copy())


@dataclass(frozen=True)
class Markers3D:
    """3D marker positions of one frame (reconstruction, paper section 4.1).

    xyz_m (N, 3) camera optical frame, metres, NaN where no 3D point; residual_px (N,) RMS
    reprojection residual over the views used (NaN where no point); views_used (N,) uint8 bit
    mask, bit v set when view v contributed.
    """

    frame: int
    stamp_ns: int
    xyz_m: np.ndarray
    residual_px: np.ndarray
    views_used: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.xyz_m).all(axis=1)


@dataclass(frozen=True)
class HeadPose:
    """The head frame in the camera frame (paper section 4.2): x_cam = R x_head + t_m.

    ``held`` is True when too few rigid markers were reconstructed (or imaged) this frame and
    the last pose is repeated; ``n_rigid`` how many rigid markers gave the pose;
    ``from_images`` that fewer than three were reconstructed and the pose was fitted to their
    images alone (``head_pose.pose_from_images``).
    """

    frame: int
    stamp_ns: int
    R: np.ndarray
    t_m: np.ndarray
    held: bool = False
    n_rigid: int = 0
    from_images: bool = False


@dataclass(frozen=True)
class FacialMotion:
    """Marker positions in the head frame with head motion removed (paper section 4.2).

    xyz_m (N, 3) head frame, metres, NaN where missing; neutral_m (N, 3) the same markers in
    the neutral frame. The facial motion of the paper is ``displacement_m`` = xyz - neutral.
    """

    frame: int
    stamp_ns: int
    xyz_m: np.ndarray
    neutral_m: np.ndarray

    @property
    def displacement_m(self) -> np.ndarray:
        return self.xyz_m - self.neutral_m


@dataclass(frozen=True)
class Blendshapes:
    """Blendshape weights of one frame (``/facecap/blendshapes``, ``blendshapes.csv``).

    names (K,) the shape names (ARKit's 52 in Apple's order for the solver's output,
    ``facecap_animator.arkit.ARKIT_NAMES``); weights (K,) in [0, 1].
    """

    frame: int
    stamp_ns: int
    names: tuple
    weights: np.ndarray


@dataclass(frozen=True)
class FaceMesh:
    """The deformed face model of one frame (the animator's output, paper section 5.2).

    vertices_m (V, 3) head frame, metres, in the model's vertex order (triangles are the
    model's); eye_closure (2,) [left, right] eyelid closure in [0, 1] (0 open, 1 closed: the
    blink process, usable as eyeBlinkLeft / eyeBlinkRight); jaw_angle_rad the jaw rotation about
    the hinge axis of the jaw rule (0 at rest, positive opening).
    """

    frame: int
    stamp_ns: int
    vertices_m: np.ndarray
    eye_closure: np.ndarray
    jaw_angle_rad: float = 0.0


@dataclass(frozen=True)
class Mirror:
    """One mirror plane ``u . x = d`` in the camera optical frame (paper section 4.1, eq. 4):
    u (3,) unit normal with c < 0, d_m metres (negative: the camera is on the normal's side);
    residual_px the RMS reprojection residual of the mirror view over the frames it was
    estimated from; view the session view it belongs to (mirror_left / mirror_right)."""

    view: str
    u: np.ndarray
    d_m: float
    residual_px: float = float("nan")


@dataclass(frozen=True)
class Reconstruction:
    """What the reconstructor produces for one frame (paper section 4).

    ``pending`` is True while the mirror planes (or the neutral frame) are not known yet: then
    markers_3d is all NaN, head_pose and facial_motion are None, and the reconstructor hands the
    frame again, reconstructed, once they are known. ``mirrors`` is the tuple of
    :class:`Mirror` in use (empty while pending); ``rejected`` (N,) bool marks markers seen in
    two or more views whose reprojection residual exceeded ``max_residual_px`` (no point);
    ``single_view`` (N,) bool those seen in one view only (no point, none guessed).
    """

    markers_3d: Markers3D
    head_pose: HeadPose | None
    facial_motion: FacialMotion | None
    mirrors: tuple = ()
    rejected: np.ndarray | None = None
    single_view: np.ndarray | None = None
    pending: bool = False

    @property
    def frame(self) -> int:
        return self.markers_3d.frame

    @property
    def stamp_ns(self) -> int:
        return self.markers_3d.stamp_ns
