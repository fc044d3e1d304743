"""``facecap reconstruct`` on a rig capture's markers_2d.csv (ground-truth 2D with noise)."""
import json

import numpy as np
import pytest
import yaml

from facecap_bringup.cli import main
from facecap_common.csvfiles import HEAD_POSE_HEADER, Markers2DWriter, read_points_3d, read_table
from facecap_sim.capture import session_dict

from geometry_support import markers_2d, observations, rms_mm, simulator

FRAMES = list(range(20))


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    sim = simulator()
    d = tmp_path_factory.mktemp("capture")
    sim.rig.camera.save(d / "camera_info.yaml")
    session = session_dict(sim, sim.truth(0), "camera_info.yaml")
    session["reconstruction"] = {"plane_frames": 10}
    (d / "session.yaml").write_text(yaml.safe_dump(session, sort_keys=False))
    with Markers2DWriter(d / "markers_2d.csv", sim.rig.marker_names) as w:
        for m in markers_2d(sim, FRAMES, sigma_px=0.3, seed=4):
            w.write(m)
    return sim, d


def test_reconstruct_writes_every_file_close_to_the_truth(capture, tmp_path, capsys):
    sim, d = capture
    out = tmp_path / "out"
    argv = ["reconstruct", str(d / "markers_2d.csv"), "--session", str(d / "session.yaml"),
            "--out", str(out)]
    assert main(argv) == 0
    assert "20 frames" in capsys.readouterr().out
    names = sim.rig.marker_names
    stamps, X = read_points_3d(out / "markers_3d.csv", names)
    _, truth = observations(sim, FRAMES)
    assert rms_mm(X, truth) < 1.5 and np.isfinite(X).all(-1).mean() > 0.95
    assert stamps[5] == sim.stamp_ns(5)
    cols, pose = read_table(out / "head_pose.csv", HEAD_POSE_HEADER)
    assert len(pose) == len(FRAMES)
    _, motion = read_points_3d(out / "facial_motion.csv", names)
    rigid = [names.index(n) for n in names if n.startswith("ear_")]
    assert np.abs(motion[:, rigid] - motion[0, rigid]).max() < 0.003    # rigid set stays put
    mirrors = yaml.safe_load((out / "mirrors.yaml").read_text())
    left = mirrors["mirrors"]["mirror_left"]
    assert abs(left["d_mm"] - sim.rig.mirrors[0].d) < 3.0 and left["u"][2] < 0
    report = json.loads((out / "reconstruction.json").read_text())
    assert report["frames"] == 20 and report["planes"]["method"] == "refined"

    # outputs are not overwritten without --force; then the mirrors are reused
    assert main(argv) == 2
    assert "would overwrite" in capsys.readouterr().err
    assert main(argv + ["--force", "--mirrors", str(out / "mirrors.yaml")]) == 0
    again = json.loads((out / "reconstruction.json").read_text())
    assert again["planes"]["method"] == "file"


def test_a_malformed_markers_csv_is_one_line(capture, tmp_path, capsys):
    sim, d = capture
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,stamp_ns,marker\n")
    argv = ["reconstruct", str(bad), "--session", str(d / "session.yaml"), "--out",
            str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "header" in err
