"""Camera intrinsics in the ROS ``camera_info`` YAML format (what ``camera_calibration`` writes).

The pinhole + plumb_bob model of OpenCV / Zhang calibration (paper section 4): ``K`` is the 3x3
camera matrix, ``D`` the distortion coefficients (k1, k2, p1, p2, k3) of raw image pixels.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from .errors import SessionError
from .yamlfile import read_yaml

DISTORTION_MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
#: The coefficients facecap's projection models (plumb_bob: k1, k2, p1, p2, k3); a
#: rational_polynomial calibration whose k4-k6 are zero is the same model.
MODELLED_COEFFICIENTS = 5


def unsupported_distortion(model: str, D) -> str | None:
    """Why a camera_info's distortion cannot be used (None: it can): facecap undistorts and
    projects with the plumb_bob model everywhere (the tracker's kernels, the triangulation), so
    an equidistant (fisheye) lens, or rational_polynomial terms k4-k6, would be read wrongly
    without a word."""
    D = np.asarray(D, float).ravel()
    if model not in DISTORTION_MODELS:
        return f"'{model}' is not one of {', '.join(DISTORTION_MODELS)}"
    if model == "equidistant" and np.any(D):
        return ("the equidistant (fisheye) distortion model is not supported: facecap uses the "
                "plumb_bob model (k1, k2, p1, p2, k3); calibrate with `facecap calibrate`")
    if np.any(D[MODELLED_COEFFICIENTS:]):
        return (f"distortion coefficients past k3 ({model}: {D.size} given, not all zero: k4-k6, "
                f"thin prism or tilt) are not supported: facecap uses the plumb_bob model (k1, "
                f"k2, p1, p2, k3); calibrate with `facecap calibrate`")
    return None


@dataclass(frozen=True)
class CameraIntrinsics:
    """Intrinsics of the one physical camera; pixel coordinates are raw (distorted)."""

    width: int
    height: int
    K: np.ndarray  # (3, 3) float64
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))  # (n,) float64
    distortion_model: str = "plumb_bob"
    name: str = "facecap_camera"

    @classmethod
    def from_focal(cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
                   D=None, name: str = "facecap_camera") -> "CameraIntrinsics":
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(int(width), int(height), K, np.zeros(5) if D is None else np.asarray(D, float),
                   "plumb_bob", name)

    @property
    def P(self) -> np.ndarray:
        """3x4 projection matrix of the (unrectified, monocular) camera: [K | 0]."""
        return np.hstack([self.K, np.zeros((3, 1))])

    def to_camera_info_dict(self) -> dict:
        """The ROS camera_info YAML mapping."""
        def mat(a, rows, cols):
            return {"rows": rows, "cols": cols, "data": [float(v) for v in np.ravel(a)]}
        return {
            "image_width": int(self.width),
            "image_height": int(self.height),
            "camera_name": self.name,
            "camera_matrix": mat(self.K, 3, 3),
            "distortion_model": self.distortion_model,
            "distortion_coefficients": mat(self.D, 1, len(self.D)),
            "rectification_matrix": mat(np.eye(3), 3, 3),
            "projection_matrix": mat(self.P, 3, 4),
        }

    @classmethod
    def from_camera_info_dict(cls, d, where: str = "camera_info") -> "CameraIntrinsics":
        """Parse a ROS camera_info mapping; raises :class:`SessionError` naming the bad key."""
        if not isinstance(d, dict):
            raise SessionError(f"{where}: expected a mapping, got {type(d).__name__}")

        def need(key):
            if key not in d:
                raise SessionError(f"{where}: missing key '{key}'")
            return d[key]

        def matrix(key, shape):
            m = need(key)
            data = m.get("data") if isinstance(m, dict) else m
            try:
                a = np.asarray(data, dtype=float)
            except (TypeError, ValueError):
                raise SessionError(f"{where}.{key}: expected numbers") from None
            if shape is not None and a.size != int(np.prod(shape)):
                raise SessionError(f"{where}.{key}: expected {int(np.prod(shape))} numbers, "
                                   f"got {a.size}")
            if not np.all(np.isfinite(a)):
                raise SessionError(f"{where}.{key}: values must be finite")
            return a.reshape(shape) if shape is not None else a.ravel()

        width, height = need("image_width"), need("image_height")
        for key, v in (("image_width", width), ("image_height", height)):
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise SessionError(f"{where}.{key}: expected a positive integer, got {v!r}")
        K = matrix("camera_matrix", (3, 3))
        if K[0, 0] <= 0 or K[1, 1] <= 0:
            raise SessionError(f"{where}.camera_matrix: focal lengths must be positive")
        model = d.get("distortion_model", "plumb_bob")
        D = matrix("distortion_coefficients", None) if "distortion_coefficients" in d \
            else np.zeros(5)
        problem = unsupported_distortion(model, D)
        if problem:
            raise SessionError(f"{where}.distortion_model: {problem}")
        return cls(width, height, K, D, model, str(d.get("camera_name", "facecap_camera")))

    @classmethod
    def load(cls, path) -> "CameraIntrinsics":
        return cls.from_camera_info_dict(read_yaml(path, "camera_info file"), where=str(path))

    def save(self, path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_camera_info_dict(), sort_keys=False))

