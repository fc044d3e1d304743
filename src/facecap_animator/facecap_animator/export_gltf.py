"""Binary glTF (.glb) of an animated face mesh: morph targets with a weights animation.

The mesh is the model's neutral shape; the captured frames (F, V, 3) become a small set of morph
targets, the principal components of the frames' displacements (an SVD; as many as it takes to
reproduce every vertex of every frame within :data:`PCA_TOLERANCE_M`, at most
``max_targets``), and one animation whose sampler gives, at each frame's time (its stamp minus
the first stamp), the weights of those targets (LINEAR). Every glTF viewer plays that (three.js,
Blender, Babylon, the Khronos sample viewer). The glTF frame is +Y up with the face looking
along +Z: the head frame (x right, y down, z away from the camera) turned 180 degrees about x.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as g

from facecap_common.errors import FacecapError

from .face_model import FaceModel

__all__ = ["export_glb", "ExportError", "PCA_TOLERANCE_M", "MAX_MORPH_TARGETS"]

PCA_TOLERANCE_M = 5e-5          # largest vertex error of the morph-target reconstruction (0.05 mm)
MAX_MORPH_TARGETS = 64
HEAD_TO_GLTF = np.diag([1.0, -1.0, -1.0])      # 180 degrees about x: y up, face toward +z
_ALIGN = 4
#: Singular values below this fraction of the largest are numerical zero (no target).
_RANK_TOLERANCE = 1e-12


class ExportError(FacecapError):
    """An export cannot be written (bad frames or path)."""


def _vertex_normals(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    out = np.zeros_like(V)
    for k in range(3):
        np.add.at(out, T[:, k], n)
    length = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.where(length > 0, out / np.where(length > 0, length, 1), [0.0, 0.0, 1.0])
    return out


def morph_basis(displacements: np.ndarray, tolerance_m: float = PCA_TOLERANCE_M,
                max_targets: int = MAX_MORPH_TARGETS) -> tuple[np.ndarray, np.ndarray, float]:
    """Morph targets (K, V, 3) and weights (F, K) with displacements ~ weights @ targets, from
    displacements (F, V, 3); and the largest vertex error (m) of that reconstruction.

    The SVD goes through the (F, F) Gram matrix (F frames << 3V coordinates: 30 ms instead of
    ~2 s for 75 frames of 8k vertices); W @ Vt[:K] = U_K U_K^T D is then the projection onto
    the first K principal components whatever the conditioning of the small singular values.
    A vertex's residual energy summed over the frames bounds its error in every frame from
    above, and its mean over the frames bounds it from below: the exact error is evaluated only
    on the vertices above the tolerance by the first, and only for K the second cannot rule
    out."""
    F, V, _ = displacements.shape
    D = displacements.reshape(F, -1)
    if not np.abs(D).max(initial=0.0) > 0:
        return np.zeros((0, V, 3)), np.zeros((F, 0)), 0.0
    lam, U = np.linalg.eigh(D @ D.T)
    U, S = U[:, ::-1], np.sqrt(np.maximum(lam[::-1], 0.0))
    rank = max(int((S > S[0] * _RANK_TOLERANCE).sum()), 1)
    SVt = U[:, :rank].T @ D                                        # (rank, 3V) = S Vt
    # left[K, v]: vertex v's energy over all frames in the components K and after
    left = np.cumsum((SVt.reshape(rank, V, 3) ** 2).sum(axis=2)[::-1], axis=0)[::-1]
    tol2 = tolerance_m ** 2
    last = min(max_targets, rank)
    for K in range(1, last + 1):
        if K == last:
            break
        if left[K].max() / F > tol2:          # some vertex is off by more in some frame
            continue
        verts = np.flatnonzero(left[K] > tol2)
        cols = (3 * verts[:, None] + np.arange(3)).ravel()
        r = (D[:, cols] - U[:, :K] @ SVt[:K, cols]).reshape(F, len(verts), 3)
        if np.einsum("fvc,fvc->fv", r, r).max(initial=0.0) <= tol2:
            break
    # the largest vertex error: sqrt of the largest squared norm (sqrt is monotonic: the same
    # number as the max of np.linalg.norm(axis=2), without F x V square roots)
    r = (U[:, :K] @ SVt[:K] - D).reshape(F, V, 3)
    err = float(np.sqrt((r * r).sum(axis=2).max()))
    W = U[:, :K] * S[:K]
    # scale each target to the largest displacement it carries, weights to about [-1, 1]
    scale = np.abs(W).max(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    return (SVt[:K] / S[:K, None] * scale[:, None]).reshape(K, V, 3), W / scale, err


class _Blob:
    """The binary buffer: bufferViews appended 4-byte aligned."""

    def __init__(self, gltf: g.GLTF2):
        self.gltf, self.data = gltf, bytearray()

    def add(self, array: np.ndarray, target: int | None, component: int, kind: str,
            minmax: bool = False) -> int:
        raw = np.ascontiguousarray(array).tobytes()
        pad = (-len(self.data)) % _ALIGN
        self.data += b"\0" * pad
        view = g.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(raw),
                            target=target)
        self.data += raw
        self.gltf.bufferViews.append(view)
        a = np.asarray(array)
        acc = g.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component,
                         count=len(a), type=kind)
        if minmax:
            flat = a.reshape(len(a), -1)
            acc.min = [float(v) for v in flat.min(axis=0)]
            acc.max = [float(v) for v in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def export_glb(path, model: FaceModel, frames_vertices: np.ndarray, stamps_ns, *,
               max_targets: int = MAX_MORPH_TARGETS, tolerance_m: float = PCA_TOLERANCE_M
               ) -> dict:
    """Write ``path`` (.glb): the model (triangles, normals, vertex colours) with morph targets
    and a weights animation reproducing frames_vertices (F, V, 3) (head frame, m) at the times
    of stamps_ns (F,). Returns a summary: frames, morph_targets, max_error_m, bytes."""
    path = Path(path)
    Vf = np.asarray(frames_vertices, float)
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    if Vf.ndim != 3 or Vf.shape[1:] != model.vertices.shape:
        raise ExportError(f"{path}: expected frames of shape (F, {model.n_vertices}, 3), got "
                          f"{Vf.shape}")
    if len(Vf) == 0 or len(stamps) != len(Vf):
        raise ExportError(f"{path}: need one stamp per frame and at least one frame "
                          f"({len(Vf)} frames, {len(stamps)} stamps)")
    if len(stamps) > 1 and not (np.diff(stamps) > 0).all():
        raise ExportError(f"{path}: frame stamps must increase")
    if not np.isfinite(Vf).all():
        raise ExportError(f"{path}: frame vertices contain NaN/inf")
    targets, weights, err = morph_basis(Vf - model.vertices, tolerance_m, max_targets)
    K = len(targets)

    gltf = g.GLTF2(asset=g.Asset(version="2.0", generator="facecap export_glb"))
    blob = _Blob(gltf)
    base = (model.vertices @ HEAD_TO_GLTF).astype(np.float32)
    normals = (_vertex_normals(model.vertices, model.triangles) @ HEAD_TO_GLTF).astype(np.float32)
    idx = blob.add(model.triangles.astype(np.uint32).reshape(-1), g.ELEMENT_ARRAY_BUFFER,
                   g.UNSIGNED_INT, g.SCALAR)
    pos = blob.add(base, g.ARRAY_BUFFER, g.FLOAT, g.VEC3, minmax=True)
    nrm = blob.add(normals, g.ARRAY_BUFFER, g.FLOAT, g.VEC3)
    col = blob.add(np.clip(model.colours, 0, 1).astype(np.float32), g.ARRAY_BUFFER, g.FLOAT,
                   g.VEC3)
    morph = [{"POSITION": blob.add((t @ HEAD_TO_GLTF).astype(np.float32), g.ARRAY_BUFFER,
                                   g.FLOAT, g.VEC3, minmax=True)} for t in targets]
    prim = g.Primitive(attributes=g.Attributes(POSITION=pos, NORMAL=nrm, COLOR_0=col),
                       indices=idx, material=0, mode=g.TRIANGLES,
                       targets=[g.Attributes(**m) for m in morph] or None)
    names = [f"pc{k:02d}" for k in range(K)]
    gltf.meshes.append(g.Mesh(name=model.name, primitives=[prim],
                              weights=[0.0] * K if K else None,
                              extras={"targetNames": names} if K else {}))
    gltf.materials.append(g.Material(
        name="skin", doubleSided=True,
        pbrMetallicRoughness=g.PbrMetallicRoughness(baseColorFactor=[1, 1, 1, 1],
                                                    metallicFactor=0.0, roughnessFactor=0.7)))
    gltf.nodes.append(g.Node(name="face", mesh=0))
    gltf.scenes.append(g.Scene(name="facecap", nodes=[0]))
    gltf.scene = 0
    if K:
        times = ((stamps - stamps[0]) * 1e-9).astype(np.float32)
        t_acc = blob.add(times, None, g.FLOAT, g.SCALAR, minmax=True)
        w_acc = blob.add(weights.astype(np.float32).reshape(-1), None, g.FLOAT, g.SCALAR)
        gltf.animations.append(g.Animation(
            name="capture",
            samplers=[g.AnimationSampler(input=t_acc, output=w_acc, interpolation="LINEAR")],
            channels=[g.AnimationChannel(sampler=0,
                                         target=g.AnimationChannelTarget(node=0, path="weights"))]))
    gltf.buffers.append(g.Buffer(byteLength=len(blob.data)))
    gltf.set_binary_blob(bytes(blob.data))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        gltf.save_binary(str(path))
    except OSError as e:
        raise ExportError(f"{path}: cannot write ({e.strerror})") from None
    return {"frames": int(len(Vf)), "morph_targets": K, "max_error_m": err,
            "bytes": path.stat().st_size}
