"""Marker-trajectory exports for other mocap tools: C3D (via ezc3d) and TRC (OpenSim).

Both take the 3D marker positions of a capture, (F, N, 3) metres in the camera optical frame
with NaN where a marker has no point, the marker names and the frame rate; both write
millimetres. C3D marks a missing point the standard way (residual -1, coordinates 0); TRC leaves
its cells empty, as OpenSim reads them. The CSV layout is ``markers_3d.csv``
(:mod:`facecap_common.csvfiles`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from facecap_common.errors import FacecapError

MM_PER_M = 1000.0
# C3D: residual of a valid point (we have a reprojection residual in pixels, not millimetres:
# 0 says "valid, residual unknown"); -1 marks a missing point (C3D standard).
C3D_VALID_RESIDUAL = 0.0
C3D_MISSING_RESIDUAL = -1.0


class ExportError(FacecapError):
    """An export cannot be written (no frames, bad shapes, unwritable path)."""


def _check(xyz_m: np.ndarray, names: Sequence[str], rate_hz: float) -> np.ndarray:
    xyz = np.asarray(xyz_m, float)
    if xyz.ndim != 3 or xyz.shape[2] != 3 or xyz.shape[1] != len(names):
        raise ExportError(f"expected marker positions (F, {len(names)}, 3), got {xyz.shape}")
    if not len(xyz):
        raise ExportError("no frames to export")
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise ExportError(f"frame rate must be positive, got {rate_hz}")
    return xyz


def write_c3d(path, xyz_m: np.ndarray, names: Sequence[str], rate_hz: float) -> dict:
    """``path`` (.c3d): POINT data in mm with the marker labels and rate; returns a summary."""
    import ezc3d

    xyz = _check(xyz_m, names, rate_hz) * MM_PER_M
    F, N = xyz.shape[:2]
    valid = np.isfinite(xyz).all(axis=2)                             # (F, N)
    points = np.zeros((4, N, F))
    points[:3] = np.where(valid[..., None], xyz, 0.0).transpose(2, 1, 0)
    points[3] = 1.0
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [float(rate_hz)]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = [str(n) for n in names]
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["data"]["points"] = points
    residuals = np.where(valid, C3D_VALID_RESIDUAL, C3D_MISSING_RESIDUAL).T[None]   # (1, N, F)
    c3d["data"]["meta_points"] = {"residuals": residuals,
                                  "camera_masks": np.zeros((7, N, F), bool)}
    try:
        c3d.write(str(path))
    except Exception as e:  # noqa: BLE001 - ezc3d raises RuntimeError with its own message
        raise ExportError(f"{path}: cannot write C3D ({e})") from None
    return {"frames": F, "markers": N, "points": int(valid.sum())}


def write_trc(path, xyz_m: np.ndarray, names: Sequence[str], rate_hz: float,
              stamps_ns: np.ndarray | None = None) -> dict:
    """``path`` (.trc) in OpenSim's layout: the 5 header lines (PathFileType 4, rates, counts,
    units mm), the ``Frame#``/``Time`` columns and X/Y/Z per marker, tab separated."""
    xyz = _check(xyz_m, names, rate_hz) * MM_PER_M
    F, N = xyz.shape[:2]
    t = np.arange(F) / rate_hz if stamps_ns is None else \
        (np.asarray(stamps_ns, np.int64) - int(stamps_ns[0])) * 1e-9
    lines = [f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
             "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\t"
             "OrigDataStartFrame\tOrigNumFrames",
             f"{rate_hz:g}\t{rate_hz:g}\t{F}\t{N}\tmm\t{rate_hz:g}\t1\t{F}",
             "Frame#\tTime\t" + "\t\t\t".join(names) + "\t\t",
             "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(N))]
    cells = np.char.mod("%.4f", np.nan_to_num(xyz)).astype(object)
    cells[~np.isfinite(xyz)] = ""
    body = [f"{f + 1}\t{t[f]:.6f}\t" + "\t".join(cells[f].ravel()) for f in range(F)]
    try:
        Path(path).write_text("\n".join(lines + [""] + body) + "\n")
    except OSError as e:
        raise ExportError(f"{path}: cannot write TRC ({e.strerror})") from None
    return {"frames": F, "markers": N, "points": int(np.isfinite(xyz).all(axis=2).sum())}
