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


def test_a_later_take_measured_against_the_first_ones_head_frame(capture, tmp_path, capsys):
    """head_frame.yaml of one run, given to the next (``--head-frame``): the second take (here
    the capture's frames 10-19 alone, the face moved since frame 0) gets the first take's head
    frame and neutral face, so its facial motion is the first run's (to 0.03 mm, the noise of
    its own poses); on its own its neutral frame is its first, and the motion is measured from
    there instead (3.8 mm apart). A head frame of another session is refused in one line."""
    sim, d = capture
    names = sim.rig.marker_names
    whole = tmp_path / "whole"
    base = ["--session", str(d / "session.yaml"), "--mirrors"]
    assert main(["reconstruct", str(d / "markers_2d.csv"), "--out", str(whole)] + base
                + [str(_mirrors(capture, tmp_path))]) == 0
    frame = yaml.safe_load((whole / "head_frame.yaml").read_text())
    assert frame["neutral_frame"] == 0 and frame["last_pose"]["frame"] == FRAMES[-1]
    assert set(frame["neutral_mm"]) == set(names)
    later = tmp_path / "later.csv"
    with Markers2DWriter(later, names) as w:
        for m in markers_2d(sim, FRAMES, sigma_px=0.3, seed=4)[10:]:
            w.write(m)
    runs = {}
    for name, extra in (("alone", []), ("handed", ["--head-frame",
                                                    str(whole / "head_frame.yaml")])):
        assert main(["reconstruct", str(later), "--out", str(tmp_path / name)] + base
                    + [str(whole / "mirrors.yaml")] + extra) == 0
        runs[name] = read_points_3d(tmp_path / name / "facial_motion.csv", names)[1][10:]
    first = read_points_3d(whole / "facial_motion.csv", names)[1][10:]
    handed, alone = (np.nanmax(np.abs(runs[k] - first)) for k in ("handed", "alone"))
    assert handed < 0.0002 and alone > 0.002, (handed, alone)   # 0.03 mm and 3.8 mm

    other = yaml.safe_load((whole / "head_frame.yaml").read_text())
    other["neutral_mm"]["someone_elses_marker"] = [0.0, 0.0, 0.0]
    (tmp_path / "other.yaml").write_text(yaml.safe_dump(other))
    capsys.readouterr()
    assert main(["reconstruct", str(later), "--out", str(tmp_path / "refused")] + base
                + [str(whole / "mirrors.yaml"), "--head-frame", str(tmp_path / "other.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "someone_elses_marker" in err and "another session" in err


def _mirrors(capture, tmp_path):
    """The capture's planes (one estimate for the runs of a test)."""
    sim, d = capture
    out = tmp_path / "planes"
    assert main(["reconstruct", str(d / "markers_2d.csv"), "--session", str(d / "session.yaml"),
                 "--out", str(out)]) == 0
    return out / "mirrors.yaml"
