"""Exports for other mocap tools: C3D read back with ezc3d, TRC in OpenSim's layout, and
``facecap export`` from a bag that ``facecap process`` wrote (issue 9, items 4-5)."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import REPO
from facecap_bringup.cli import main as facecap
from facecap_bringup.exports import ExportError, write_c3d, write_trc

NAMES = ("chin", "lip_top", "ear_l")


def _xyz():
    rng = np.random.default_rng(2)
    xyz = rng.normal(0, 0.05, (5, 3, 3)) + [0.0, 0.0, 0.55]
    xyz[2, 1] = np.nan                                    # a marker without a point
    return xyz


def test_c3d_round_trip_in_millimetres_with_labels_and_rate(tmp_path):
    import ezc3d

    xyz = _xyz()
    assert write_c3d(tmp_path / "m.c3d", xyz, NAMES, 30.0)["points"] == 14
    c = ezc3d.c3d(str(tmp_path / "m.c3d"))
    assert list(c["parameters"]["POINT"]["LABELS"]["value"]) == list(NAMES)
    assert c["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert c["header"]["points"]["frame_rate"] == pytest.approx(30.0)
    pts = c["data"]["points"][:3].transpose(2, 1, 0)            # (F, N, 3)
    ok = np.isfinite(xyz).all(axis=2)
    np.testing.assert_allclose(pts[ok], 1000 * xyz[ok], atol=1e-3)
    assert np.isnan(pts[2, 1]).all() or c["data"]["meta_points"]["residuals"][0, 1, 2] < 0


def test_trc_follows_the_opensim_layout(tmp_path):
    xyz = _xyz()
    write_trc(tmp_path / "m.trc", xyz, NAMES, 30.0)
    lines = (tmp_path / "m.trc").read_text().splitlines()
    assert lines[0].startswith("PathFileType\t4\t(X/Y/Z)")
    assert lines[2].split("\t")[:5] == ["30", "30", "5", "3", "mm"]
    assert lines[3].split("\t")[:3] == ["Frame#", "Time", "chin"]
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"]
    row = lines[6].split("\t")                                   # frame 1 after the blank line
    assert row[0] == "1" and float(row[2]) == pytest.approx(1000 * xyz[0, 0, 0], abs=1e-3)
    assert lines[8].split("\t")[5:8] == ["", "", ""]            # frame 3, lip_top missing


def test_bad_shapes_are_one_line():
    with pytest.raises(ExportError, match=r"expected marker positions \(F, 3, 3\)"):
        write_c3d("x.c3d", np.zeros((2, 4, 3)), NAMES, 30.0)
    with pytest.raises(ExportError, match="no frames"):
        write_trc("x.trc", np.zeros((0, 3, 3)), NAMES, 30.0)


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    out = tmp_path_factory.mktemp("processed")
    sim = out / "sim"
    assert facecap(["sim", "--out", str(sim), "--frames", "36", "--clean", "--seed", "4",
                    "--bag", str(sim / "take.mcap")]) == 0
    assert facecap(["process", str(sim / "take.mcap"), "--out", str(out / "p"), "--quiet",
                    "--no-rrd"]) == 0
    return out


@pytest.mark.parametrize("fmt", ["c3d", "trc", "csv", "glb"])
def test_export_from_the_bag_of_a_processed_take(processed, fmt, tmp_path):
    import ezc3d

    from facecap_common.csvfiles import read_points_3d
    from facecap_common.session import load_session

    session = load_session(processed / "sim" / "session.yaml")
    out = tmp_path / f"take.{fmt}"
    assert facecap(["export", str(processed / "p" / "capture.mcap"), "--to", fmt,
                    "--out", str(out)]) == 0
    stamps, xyz = read_points_3d(processed / "p" / "markers_3d.csv", session.marker_names)
    if fmt == "c3d":
        c = ezc3d.c3d(str(out))
        pts = c["data"]["points"][:3].transpose(2, 1, 0)
        ok = np.isfinite(xyz).all(axis=2)
        np.testing.assert_allclose(pts[ok], 1000 * xyz[ok], atol=0.01)
        assert c["header"]["points"]["frame_rate"] == pytest.approx(30.0, rel=1e-3)
        # facecap process wrote the same file
        d = ezc3d.c3d(str(processed / "p" / "markers.c3d"))["data"]["points"][:3]
        np.testing.assert_allclose(d.transpose(2, 1, 0)[ok], pts[ok], atol=1e-3)
    elif fmt == "csv":
        s2, x2 = read_points_3d(out, session.marker_names)
        assert list(s2) == list(stamps)
        np.testing.assert_allclose(x2, xyz, atol=1e-6, equal_nan=True)
    elif fmt == "trc":
        assert out.read_text().splitlines()[2].split("\t")[2] == str(len(stamps))
    else:
        assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"glTF"


def test_export_refuses_to_overwrite_and_names_missing_topics(processed, tmp_path, capsys):
    target = tmp_path / "x.c3d"
    target.write_bytes(b"mine")
    assert facecap(["export", str(processed / "p" / "capture.mcap"), "--to", "c3d",
                    "--out", str(target)]) == 2
    assert target.read_bytes() == b"mine" and "--force" in capsys.readouterr().err
    assert facecap(["export", str(REPO / "bags" / "sample.mcap"), "--to", "c3d",
                    "--out", str(tmp_path / "y.c3d")]) == 2
    assert "no /facecap/markers_3d messages" in capsys.readouterr().err
