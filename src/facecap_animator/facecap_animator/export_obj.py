"""An OBJ sequence of an animated face mesh: one Wavefront OBJ per frame plus an index CSV.

``DIR/face_000000.obj`` ... (vertices with their RGB colour, ``v x y z r g b``, and the model's
triangles) and ``DIR/frames.csv`` (``frame,stamp_ns,file``). Blender ("Stop-motion OBJ"),
MeshLab and Houdini read such sequences. By default the vertices are written +Y up with the face
looking along +Z, as in the glTF export (the head frame turned 180 degrees about x); with
``head_frame=True`` they stay in the head frame (x right, y down, z away from the camera).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .export_gltf import HEAD_TO_GLTF, ExportError
from .face_model import FaceModel

__all__ = ["export_obj_sequence", "INDEX_NAME"]

INDEX_NAME = "frames.csv"
NAME_PATTERN = "face_{:06d}.obj"


def export_obj_sequence(out_dir, model: FaceModel, frames_vertices: np.ndarray, stamps_ns, *,
                        head_frame: bool = False) -> list[Path]:
    """Write one OBJ per frame of frames_vertices (F, V, 3) (head frame, m) and the index CSV;
    returns the OBJ paths."""
    out = Path(out_dir)
    Vf = np.asarray(frames_vertices, float)
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if Vf.ndim != 3 or Vf.shape[1:] != model.vertices.shape or len(stamps) != len(Vf):
        raise ExportError(f"{out}: expected (F, {model.n_vertices}, 3) frames and F stamps, got "
                          f"{Vf.shape} and {stamps.shape}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExportError(f"{out}: cannot create the output folder ({e.strerror})") from None
    faces = "\n".join("f %d %d %d" % tuple(t) for t in model.triangles + 1)
    rgb = np.clip(model.colours, 0, 1)
    paths = []
    with open(out / INDEX_NAME, "w", newline="") as f:
        index = csv.writer(f)
        index.writerow(["frame", "stamp_ns", "file"])
        for i, (V, stamp) in enumerate(zip(Vf, stamps)):
            P = V if head_frame else V @ HEAD_TO_GLTF
            body = "\n".join("v %.6f %.6f %.6f %.3f %.3f %.3f" % (*p, *c) for p, c in zip(P, rgb))
            path = out / NAME_PATTERN.format(i)
            path.write_text(f"# facecap face mesh frame {i} stamp_ns {int(stamp)}\n"
                            f"o {model.name}\n{body}\n{faces}\n")
            index.writerow([i, int(stamp), path.name])
            paths.append(path)
    return paths
