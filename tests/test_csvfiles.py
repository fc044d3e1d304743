"""The offline CSV files keep their documented headers and round-trip through their readers."""
import numpy as np
import pytest

from facecap_common.csvfiles import (BLENDSHAPES_HEADER_START, HEAD_POSE_HEADER,
                                     MARKERS_2D_HEADER, BlendshapesWriter, CsvFormatError,
                                     HeadPoseWriter, Markers2DWriter, Points3DWriter,
                                     read_markers_2d, read_points_3d, read_table)
from facecap_common.stages import MarkerStatus, Markers2D

NAMES = ("a", "b", "c", "d")


def _frames():
    rng = np.random.default_rng(3)
    out = []
    for f in range(3):
        m = Markers2D.from_truth(rng.uniform(0, 700, (3, 4, 2)), rng.random((3, 4)) > 0.3, f,
                                 1_000 + f)
        m.status[0, 0], m.uv[0, 0] = MarkerStatus.PREDICTED, (5.0, 6.0)
        m.cost[m.measured], m.sigma_px[m.measured] = 0.125, 0.75
        m.cost[~m.measured] = m.sigma_px[~m.measured] = np.nan
        out.append(m)
    return out


def test_markers_2d_csv_header_rows_and_round_trip(tmp_path):
    path = tmp_path / "markers_2d.csv"
    frames = _frames()
    with Markers2DWriter(path, NAMES) as w:
        for m in frames:
            w.write(m)
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(MARKERS_2D_HEADER) == \
        "frame,stamp_ns,marker,view,x_px,y_px,status,cost,sigma_px"
    assert len(lines) - 1 == sum(int(m.tracked.sum()) for m in frames)   # lost: no row
    assert lines[1].startswith("0,1000,a,front,5.000,6.000,predicted,,")
    back = read_markers_2d(path, NAMES)
    for a, b in zip(frames, back):
        assert (a.frame, a.stamp_ns) == (b.frame, b.stamp_ns)
        assert np.array_equal(a.status, b.status)
        np.testing.assert_allclose(a.uv, b.uv, atol=1e-3)
        np.testing.assert_allclose(a.cost, b.cost, atol=1e-5)


@pytest.mark.parametrize("line,match", [
    ("0,1,zz,front,1,2,measured,0,0", "marker 'zz' is not in the session"),
    ("0,1,a,side,1,2,measured,0,0", "view 'side'"),
    ("0,1,a,front,1,2,lost,0,0", "status 'lost'"),
    ("x,1,a,front,1,2,measured,0,0", "line 2"),
])
def test_markers_2d_csv_errors_name_the_line(tmp_path, line, match):
    path = tmp_path / "m.csv"
    path.write_text(",".join(MARKERS_2D_HEADER) + "\n" + line + "\n")
    with pytest.raises(CsvFormatError, match=match):
        read_markers_2d(path, NAMES)


def test_wrong_header_is_refused(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("frame,stamp,marker\n")
    with pytest.raises(CsvFormatError, match="expected frame,stamp_ns,marker"):
        read_markers_2d(path, NAMES)


def test_points_pose_and_blendshapes(tmp_path):
    X = np.array([[0.01, 0.02, 0.5], [np.nan] * 3, [0.0, 0.0, 0.6], [0.1, 0.1, 0.7]])
    with Points3DWriter(tmp_path / "p.csv", NAMES) as w:
        w.write(0, 10, X)
        w.write(1, 20, X[::-1])
    stamps, P = read_points_3d(tmp_path / "p.csv", NAMES)
    assert list(stamps) == [10, 20]
    np.testing.assert_allclose(P[0], X, atol=1e-7)
    assert (tmp_path / "p.csv").read_text().splitlines()[1] == "0,10,a,10.0000,20.0000,500.0000"
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    with HeadPoseWriter(tmp_path / "h.csv") as w:
        w.write(0, 10, R, [0.001, 0.002, 0.5])
    names, data = read_table(tmp_path / "h.csv", HEAD_POSE_HEADER)
    assert tuple(names) == HEAD_POSE_HEADER
    np.testing.assert_allclose(data[0, 2:6], [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-6)
    np.testing.assert_allclose(data[0, 6:], [1, 2, 500])
    with BlendshapesWriter(tmp_path / "b.csv", ["jawOpen", "eyeBlinkLeft"]) as w:
        w.write(3, 30, [0.5, 1.0])
    names, data = read_table(tmp_path / "b.csv", BLENDSHAPES_HEADER_START)
    assert names == ["frame", "stamp_ns", "jawOpen", "eyeBlinkLeft"]
    np.testing.assert_allclose(data, [[3, 30, 0.5, 1.0]])
