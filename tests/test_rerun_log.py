"""``RerunLog(columns=True)`` (``facecap process``, the files of a bag) writes the same .rrd
content as one ``log`` call per entity per frame: every component of every entity at the same
frame and stamp, lost markers cleared at the same frames; read back with ``RrdReader``."""
from __future__ import annotations

from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest

from conftest import REPO
from facecap_bringup import rerun_log
from facecap_bringup.rerun_log import RerunLog
from facecap_common.bag.session import session_from_bag
from facecap_common.stages import Blendshapes, Markers2D, MarkerStatus, Mirror

SAMPLE = REPO / "bags" / "sample.mcap"
FRAMES = 40        # more than one column batch with COLUMN_ROWS patched to 16 below
T0 = 1_767_225_600 * 10**9


def _frames(session, n_frames: int, seed: int = 0):
    """Markers2D / 3D / head pose / mesh / weights of ``n_frames`` synthetic frames: markers
    measured, predicted and lost at random, a view with none at all in some frames, a frame
    without any 3D point."""
    rng = np.random.default_rng(seed)
    V, N = 3, len(session.markers)
    for f in range(n_frames):
        status = rng.choice([MarkerStatus.MEASURED, MarkerStatus.PREDICTED, MarkerStatus.LOST],
                            size=(V, N), p=[0.7, 0.15, 0.15]).astype(np.uint8)
        if f % 7 == 3:
            status[2] = MarkerStatus.LOST                   # a view lost everything
        uv = rng.uniform(0, 480, (V, N, 2))
        uv[status == MarkerStatus.LOST] = np.nan
        m2 = Markers2D(f, T0 + f * 33_333_333, uv, status, np.full((V, N), np.nan),
                       np.full((V, N), np.nan))
        xyz = rng.normal(0, 0.05, (N, 3)) + [0, 0, 0.5]
        xyz[rng.random(N) < 0.2] = np.nan
        if f == 5:
            xyz[:] = np.nan
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        mesh = rng.normal(0, 0.1, (200, 3))
        names = ("jawOpen", "mouthFunnel", "browInnerUp", "notPlotted")
        b = Blendshapes(f, m2.stamp_ns, names, rng.random(len(names)))
        yield m2, xyz, (R, rng.normal(size=3)), mesh, b


def _write(path, session, columns: bool) -> None:
    triangles = np.arange(300).reshape(-1, 3) % 200
    with RerunLog(session, save=path, columns=columns) as log:
        log.log_mirrors([Mirror("mirror_left", np.array([0.9, 0.0, -0.4]), -0.3, 0.8)],
                        np.array([0.0, 0.0, 0.5]))
        for m2, xyz, (R, t), mesh, b in _frames(session, FRAMES):
            log.set_frame(m2.frame, m2.stamp_ns)
            log.log_image(jpeg=bytes([m2.frame % 256]) * 50)
            log.log_markers_2d(m2)
            log.log_markers_3d(xyz)
            log.log_head_pose(R, t)
            log.log_face_mesh(mesh, triangles)
            log.log_blendshapes(b)


def _content(path) -> dict:
    """{(entity, component): sorted [(frame, stamp, value)]} of every non-empty cell."""
    from rerun.chunk import RrdReader

    out = defaultdict(list)
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path.startswith("/__"):
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names

        def col(name):
            c = batch.column(name)
            return (c.cast(pa.int64()) if pa.types.is_timestamp(c.type) else c).to_pylist()
        frame = col("frame") if "frame" in names else [None] * batch.num_rows
        stamp = col("stamp") if "stamp" in names else [None] * batch.num_rows
        for name in names:
            if ":" in name:
                out[chunk.entity_path, name] += [(f, s, repr(v)) for f, s, v in
                                                 zip(frame, stamp, col(name)) if v is not None]
    return {k: sorted(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    session = session_from_bag(SAMPLE)
    d = tmp_path_factory.mktemp("rrd")
    _write(d / "log.rrd", session, columns=False)
    patch = pytest.MonkeyPatch()
    patch.setattr(rerun_log, "COLUMN_ROWS", 16)     # sent in batches during the run too
    try:
        _write(d / "columns.rrd", session, columns=True)
    finally:
        patch.undo()
    return _content(d / "log.rrd"), _content(d / "columns.rrd")


def test_columns_write_what_logging_writes(both):
    logged, columns = both
    assert set(columns) == set(logged)
    for key in logged:
        assert columns[key] == logged[key], key


def test_the_recording_has_every_frame_and_the_clears(both):
    logged, _ = both
    assert len(logged["/world/camera/image", "EncodedImage:blob"]) == FRAMES
    assert len(logged["/face/mesh", "Mesh3D:vertex_positions"]) == FRAMES
    assert len(logged["/blendshapes/jawOpen", "Scalars:scalars"]) == FRAMES
    assert ("/blendshapes/notPlotted", "Scalars:scalars") not in logged
    # mirror_right lost everything in frames 3, 10, 17, ...: its points are cleared there
    cleared = {f for f, _, _ in logged["/world/camera/image/tracked/mirror_right/measured",
                                       "Clear:is_recursive"]}
    assert cleared == set(range(3, FRAMES, 7))
    assert {f for f, _, _ in logged["/world/tracked_3d", "Clear:is_recursive"]} == {5}
    assert len(logged["/world/tracked_head", "TransformAxes3D:axis_length"]) == FRAMES
