"""The offline CSV files of ``facecap process`` (DESIGN.md, "Offline files"): the one owner of
their headers and column meanings, which other tools read. Keep them exactly; extend only by new
files.

| file | columns |
|---|---|
| ``markers_2d.csv`` | ``frame,stamp_ns,marker,view,x_px,y_px,status,cost,sigma_px`` |
| ``markers_3d.csv`` | ``frame,stamp_ns,marker,x_mm,y_mm,z_mm`` (camera optical frame) |
| ``facial_motion.csv`` | the same columns in the head frame |
| ``head_pose.csv`` | ``frame,stamp_ns,qx,qy,qz,qw,x_mm,y_mm,z_mm`` (head frame in the camera frame) |
| ``blendshapes.csv`` | ``frame,stamp_ns`` then one column per blendshape name |

``markers_2d.csv``: marker = the session's marker name, view = front / mirror_left /
mirror_right, status = measured / predicted, raw (distorted) pixels; a LOST marker has no row.
3D files: one row per marker per frame that has a point. Writers are streaming (one frame at a
time, vectorised over markers); readers return per-frame stage results.
"""
from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .errors import FacecapError
from .session import VIEWS
from .stages import MarkerStatus, Markers2D

MARKERS_2D_HEADER = ("frame", "stamp_ns", "marker", "view", "x_px", "y_px", "status", "cost",
                     "sigma_px")
POINTS_3D_HEADER = ("frame", "stamp_ns", "marker", "x_mm", "y_mm", "z_mm")
HEAD_POSE_HEADER = ("frame", "stamp_ns", "qx", "qy", "qz", "qw", "x_mm", "y_mm", "z_mm")
BLENDSHAPES_HEADER_START = ("frame", "stamp_ns")
#: status words of markers_2d.csv (LOST markers have no row)
STATUS_WORDS = {MarkerStatus.MEASURED: "measured", MarkerStatus.PREDICTED: "predicted"}
_STATUS_OF_WORD = {w: s for s, w in STATUS_WORDS.items()}
_MM_FORMAT = "%.4f"
_PX_FORMAT = "%.3f"


class CsvFormatError(FacecapError):
    """A CSV file does not have the facecap layout (wrong header, bad value, unknown name)."""


class _CsvWriter:
    """A streaming CSV file with a fixed header; a context manager."""

    def __init__(self, path, header: Sequence[str]):
        self.path = Path(path)
        try:
            self._file = open(self.path, "w", newline="")
        except OSError as e:
            raise FacecapError(f"{self.path}: cannot write ({e.strerror})") from None
        self._csv = csv.writer(self._file, lineterminator="\n")
        self._csv.writerow(header)
        self.rows = 0

    def _write(self, rows: np.ndarray) -> None:
        self._csv.writerows(rows.tolist())
        self.rows += len(rows)

    def close(self) -> None:
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Markers2DWriter(_CsvWriter):
    """``markers_2d.csv``: :meth:`write` one :class:`Markers2D` per frame."""

    def __init__(self, path, marker_names: Sequence[str]):
        super().__init__(path, MARKERS_2D_HEADER)
        self.names = np.asarray(marker_names, dtype=object)

    def write(self, m: Markers2D) -> None:
        view, marker = np.nonzero(m.tracked)
        rows = np.empty((len(view), len(MARKERS_2D_HEADER)), dtype=object)
        rows[:, 0] = m.frame
        rows[:, 1] = int(m.stamp_ns)
        rows[:, 2] = self.names[marker]
        rows[:, 3] = np.asarray(VIEWS, dtype=object)[view]
        rows[:, 4:6] = np.char.mod(_PX_FORMAT, m.uv[view, marker])
        rows[:, 6] = np.where(m.status[view, marker] == MarkerStatus.MEASURED,
                              STATUS_WORDS[MarkerStatus.MEASURED],
                              STATUS_WORDS[MarkerStatus.PREDICTED])
        rows[:, 7] = _fmt_optional(m.cost[view, marker], "%.5f")
        rows[:, 8] = _fmt_optional(m.sigma_px[view, marker], "%.4f")
        self._write(rows)


class Points3DWriter(_CsvWriter):
    """``markers_3d.csv`` / ``facial_motion.csv``: :meth:`write` (N, 3) metres per frame; rows
    only for markers with a finite point, in millimetres."""

    def __init__(self, path, marker_names: Sequence[str]):
        super().__init__(path, POINTS_3D_HEADER)
        self.names = np.asarray(marker_names, dtype=object)

    def write(self, frame: int, stamp_ns: int, xyz_m: np.ndarray) -> None:
        xyz_m = np.asarray(xyz_m, float)
        (marker,) = np.nonzero(np.isfinite(xyz_m).all(axis=1))
        rows = np.empty((len(marker), len(POINTS_3D_HEADER)), dtype=object)
        rows[:, 0] = frame
        rows[:, 1] = int(stamp_ns)
        rows[:, 2] = self.names[marker]
        rows[:, 3:] = np.char.mod(_MM_FORMAT, 1000.0 * xyz_m[marker])
        self._write(rows)


class HeadPoseWriter(_CsvWriter):
    """``head_pose.csv``: :meth:`write` the head frame in the camera frame, R (3, 3), t metres."""

    def __init__(self, path):
        super().__init__(path, HEAD_POSE_HEADER)

    def write(self, frame: int, stamp_ns: int, R: np.ndarray, t_m: np.ndarray) -> None:
        from scipy.spatial.transform import Rotation

        q = Rotation.from_matrix(np.asarray(R, float)).as_quat()      # x, y, z, w
        values = np.concatenate([q, 1000.0 * np.asarray(t_m, float)])
        self._write(np.array([[frame, int(stamp_ns), *(f"{v:.6f}" for v in q),
                               *(_MM_FORMAT % v for v in values[4:])]], dtype=object))


class BlendshapesWriter(_CsvWriter):
    """``blendshapes.csv``: ``frame,stamp_ns`` then one column per name; weights in [0, 1]."""

    def __init__(self, path, names: Sequence[str]):
        super().__init__(path, BLENDSHAPES_HEADER_START + tuple(names))
        self.n = len(names)

    def write(self, frame: int, stamp_ns: int, weights: np.ndarray) -> None:
        weights = np.asarray(weights, float).reshape(self.n)
        self._write(np.array([[frame, int(stamp_ns), *np.char.mod("%.5f", weights)]],
                             dtype=object))


def _fmt_optional(values: np.ndarray, fmt: str) -> np.ndarray:
    """Formatted numbers, an empty cell where NaN."""
    out = np.char.mod(fmt, np.nan_to_num(values)).astype(object)
    out[~np.isfinite(values)] = ""
    return out


# ------------------------------------------------------------------------------------ reading
def _read_rows(path, header: Sequence[str]) -> tuple[list[str], list[list[str]]]:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise CsvFormatError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise CsvFormatError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") \
            from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise CsvFormatError(f"{path}: empty file (expected the header {','.join(header)})")
    got = [c.strip() for c in rows[0]]
    if tuple(got[:len(header)]) != tuple(header):
        raise CsvFormatError(f"{path}: header is {','.join(got)[:80]!r}, expected "
                             f"{','.join(header)}")
    return got, rows[1:]


def read_markers_2d(path, marker_names: Sequence[str]) -> list[Markers2D]:
    """Every frame of a ``markers_2d.csv`` as :class:`Markers2D`, indexed by frame number
    (frames 0..max; a frame without rows has every marker LOST). Markers are matched to the
    session by name; an unknown name, view or status raises :class:`CsvFormatError` naming the
    line."""
    path = Path(path)
    _, rows = _read_rows(path, MARKERS_2D_HEADER)
    index = {n: i for i, n in enumerate(marker_names)}
    views = {v: i for i, v in enumerate(VIEWS)}
    parsed = []
    for line, r in enumerate(rows, start=2):
        if not r:
            continue
        if len(r) < len(MARKERS_2D_HEADER):
            raise CsvFormatError(f"{path}: line {line}: expected {len(MARKERS_2D_HEADER)} "
                                 f"columns, got {len(r)}")
        try:
            frame, stamp = int(r[0]), int(r[1])
            x, y = float(r[4]), float(r[5])
            cost = float(r[7]) if r[7].strip() else np.nan
            sigma = float(r[8]) if r[8].strip() else np.nan
        except ValueError as e:
            raise CsvFormatError(f"{path}: line {line}: {e}") from None
        if r[2] not in index:
            raise CsvFormatError(f"{path}: line {line}: marker {r[2][:80]!r} is not in the "
                                 f"session")
        if r[3] not in views:
            raise CsvFormatError(f"{path}: line {line}: view {r[3][:80]!r} is not one of "
                                 f"{', '.join(VIEWS)}")
        if r[6] not in _STATUS_OF_WORD:
            raise CsvFormatError(f"{path}: line {line}: status {r[6][:80]!r} is not one of "
                                 f"{', '.join(_STATUS_OF_WORD)}")
        if frame < 0 or not (np.isfinite(x) and np.isfinite(y)):
            raise CsvFormatError(f"{path}: line {line}: negative frame or non-finite position")
        parsed.append((frame, stamp, views[r[3]], index[r[2]], x, y, _STATUS_OF_WORD[r[6]],
                       cost, sigma))
    n_frames = 1 + max((p[0] for p in parsed), default=-1)
    stamps = np.zeros(n_frames, np.int64)
    out = [Markers2D.empty(len(marker_names), f) for f in range(n_frames)]
    for frame, stamp, v, i, x, y, status, cost, sigma in parsed:
        m = out[frame]
        stamps[frame] = stamp
        m.uv[v, i] = (x, y)
        m.status[v, i] = status
        m.cost[v, i], m.sigma_px[v, i] = cost, sigma
    return [Markers2D(m.frame, int(stamps[m.frame]), m.uv, m.status, m.cost, m.sigma_px)
            for m in out]


def read_points_3d(path, marker_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """A ``markers_3d.csv`` / ``facial_motion.csv``: stamps (F,) int64 and points (F, N, 3) in
    metres, NaN where a marker has no row."""
    path = Path(path)
    _, rows = _read_rows(path, POINTS_3D_HEADER)
    index = {n: i for i, n in enumerate(marker_names)}
    rows = [r for r in rows if r]
    try:
        frames = np.array([int(r[0]) for r in rows], int)
        stamps = np.array([int(r[1]) for r in rows], np.int64)
        xyz = np.array([[float(v) for v in r[3:6]] for r in rows], float).reshape(-1, 3)
    except (ValueError, IndexError) as e:
        raise CsvFormatError(f"{path}: malformed row ({e})") from None
    unknown = [r[2] for r in rows if r[2] not in index]
    if unknown:
        raise CsvFormatError(f"{path}: marker {unknown[0][:80]!r} is not in the session")
    marker = np.array([index[r[2]] for r in rows], int)
    F = 1 + (int(frames.max()) if len(frames) else -1)
    out = np.full((F, len(marker_names), 3), np.nan)
    out[frames, marker] = xyz / 1000.0
    frame_stamps = np.zeros(F, np.int64)
    frame_stamps[frames] = stamps
    return frame_stamps, out


def read_table(path, header_start: Iterable[str]) -> tuple[list[str], np.ndarray]:
    """A numeric CSV whose header starts with ``header_start`` (head_pose.csv, blendshapes.csv):
    the column names and an (R, C) float array."""
    header_start = tuple(header_start)
    names, rows = _read_rows(path, header_start)
    try:
        data = np.array([[float(v) for v in r] for r in rows if r], float)
    except ValueError as e:
        raise CsvFormatError(f"{path}: {e}") from None
    return names, data.reshape(-1, len(names))
