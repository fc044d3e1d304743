"""``facecap process``: the offline pipeline on the sample bag and on a rendered video (issue 5,
section 3): the files of DESIGN.md's "Offline files" table, deterministic, checked against the
ground truth; refuses to replace an earlier run without --force."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import REPO
from facecap_bringup.cli import main as facecap
from facecap_common.csvfiles import MARKERS_2D_HEADER, read_markers_2d

SAMPLE = REPO / "bags" / "sample.mcap"
FRAMES = 30


@pytest.fixture(scope="module")
def processed(tmp_path_factory):
    out = tmp_path_factory.mktemp("process")
    assert facecap(["process", str(SAMPLE), "--out", str(out), "--max-frames", str(FRAMES),
                    "--quiet"]) == 0
    return out


def test_process_writes_the_files_of_every_stage(processed):
    for name in ("markers_2d.csv", "capture.mcap", "facecap.rrd", "report.json",
                 "markers_3d.csv", "facial_motion.csv", "head_pose.csv", "mirrors.yaml"):
        assert (processed / name).stat().st_size > 0, name
    header = (processed / "markers_2d.csv").read_text().splitlines()[0]
    assert header == ",".join(MARKERS_2D_HEADER)


def test_process_tracks_the_sample_against_its_ground_truth(processed):
    report = json.loads((processed / "report.json").read_text())
    assert report["frames"] == FRAMES
    acc = report["tracking_accuracy"]
    assert acc["frames_matched"] == FRAMES
    # regression bounds (measured on the whole sample: 1.34 px, coverage 0.73, 2-3 % gross);
    # the targets are bench/tracker.py's (docs/tracking.md)
    assert acc["rms_px"] < 2.0 and acc["coverage"] > 0.65 and acc["gross_share"] < 0.05


def test_process_removes_the_head_motion_of_the_sample_with_its_ears(processed):
    """The sample's rigid set is the paper's four ear markers; from frame ~11 on fewer than three
    of them are reconstructed (each seen in one mirror, edge-on in the front view), where
    section 4.2 holds the last pose (rotation since the neutral frame 3.4 deg RMS off the
    truth over these 30 frames, 6 deg at the end). The reconstructor poses them from the ears'
    images (head_pose.pose_from_images): measured 0.94 deg RMS."""
    from scipy.spatial.transform import Rotation

    from facecap_common.bag import BagReader
    from facecap_common.csvfiles import HEAD_POSE_HEADER, read_table
    from facecap_common.wire.pose import pose_from_msg

    truth = [pose_from_msg(msg)[0] for _, msg, _, _ in
             BagReader(SAMPLE).messages(topics=["/facecap/ground_truth/head_pose"])]  # by frame
    _, rows = read_table(processed / "head_pose.csv", HEAD_POSE_HEADER)
    got = Rotation.from_quat(rows[:, 2:6])
    true = Rotation.from_matrix(np.stack([truth[int(f)] for f in rows[:, 0]]))
    # the head's rotation since the neutral (first) frame, estimated against true
    err = np.degrees(((got * got[0].inv()).inv() * (true * true[0].inv())).magnitude())
    report = json.loads((processed / "reconstruction.json").read_text())
    assert report["head_pose_held_frames"] == 0 and report["head_pose_from_images_frames"] > 10
    assert np.sqrt(np.mean(err ** 2)) < 2.0, np.round(err, 1)


def test_process_from_a_later_frame_finds_the_markers_again(tmp_path):
    """--start-frame 40: the session's positions were clicked on frame 0, so the tracker
    registers the layout in frame 40 (tracker.initialise: auto) instead of starting on the wrong
    dots (seeds there: 6-12 px RMS, bench/initialise.py)."""
    out = tmp_path / "late"
    assert facecap(["process", str(SAMPLE), "--out", str(out), "--start-frame", "40",
                    "--max-frames", "20", "--no-rrd", "--no-bag", "--quiet"]) == 0
    acc = json.loads((out / "report.json").read_text())["tracking_accuracy"]
    assert acc["frames_matched"] == 20
    assert acc["rms_px"] < 2.0 and acc["coverage"] > 0.6, acc     # measured 1.4 px, 0.70


def test_process_bag_carries_the_stage_topics_and_the_csv_matches_it(processed):
    from facecap_common.bag import BagReader
    from facecap_common.bag.session import session_from_bag
    from facecap_common.wire.markers import markers_2d_from_msg

    session = session_from_bag(SAMPLE)
    counts = BagReader(processed / "capture.mcap").message_counts()
    assert counts["/facecap/markers_2d"] == FRAMES
    assert counts["/facecap/image_raw/compressed"] == FRAMES
    csv = read_markers_2d(processed / "markers_2d.csv", session.marker_names)
    bag = [markers_2d_from_msg(msg, len(session.markers)) for _, msg, _, _ in
           BagReader(processed / "capture.mcap").messages(topics=["/facecap/markers_2d"])]
    for a, b in zip(csv, bag):
        assert a.stamp_ns == b.stamp_ns
        assert np.array_equal(a.status, b.status)
        np.testing.assert_allclose(a.uv, b.uv, atol=2e-3)


def test_process_is_deterministic(processed, tmp_path):
    assert facecap(["process", str(SAMPLE), "--out", str(tmp_path), "--max-frames",
                    str(FRAMES), "--quiet", "--no-bag", "--no-rrd"]) == 0
    assert (tmp_path / "markers_2d.csv").read_bytes() == \
        (processed / "markers_2d.csv").read_bytes()


def test_process_refuses_to_replace_an_earlier_run(processed, capsys):
    before = (processed / "markers_2d.csv").read_bytes()
    assert facecap(["process", str(SAMPLE), "--out", str(processed), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "markers_2d.csv" in err and "--force" in err
    assert (processed / "markers_2d.csv").read_bytes() == before


def test_process_a_video_with_its_session(tmp_path):
    sim = tmp_path / "sim"
    assert facecap(["sim", "--out", str(sim), "--frames", "12", "--seed", "3"]) == 0
    out = tmp_path / "out"
    assert facecap(["process", str(sim / "capture.mkv"), "--session", str(sim / "session.yaml"),
                    "--out", str(out), "--quiet", "--no-rrd"]) == 0
    truth = np.load(sim / "ground_truth.npz")
    from facecap_common.session import load_session
    session = load_session(sim / "session.yaml")
    frames = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    assert len(frames) == 12
    errors = []
    for f, m in enumerate(frames):
        ok = truth["visible"][f] & m.measured
        errors.append(np.linalg.norm(m.uv[ok] - truth["uv"][f][ok], axis=1))
    assert np.sqrt(np.mean(np.concatenate(errors) ** 2)) < 2.0     # regression bound


@pytest.mark.parametrize("argv,match", [
    (["process", "nowhere.mkv", "--session", "s.yaml", "--out", "o"], "s.yaml"),
    (["process", "nowhere.mkv", "--out", "o"], "--session is required"),
])
def test_process_input_errors_are_one_line(tmp_path, monkeypatch, capsys, argv, match):
    monkeypatch.chdir(tmp_path)
    assert facecap(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and match in err


def test_process_rrd_has_the_image_and_each_views_tracks(processed):
    from rerun.chunk import RrdReader

    rows: dict = {}
    for chunk in RrdReader(str(processed / "facecap.rrd")).stream().filter(
            content="/world/**").to_chunks():
        batch = chunk.to_record_batch()
        entity = chunk.entity_path
        for name in batch.schema.names:
            key = (entity, name)
            rows[key] = rows.get(key, 0) + batch.num_rows
    assert rows[("/world/camera/image", "EncodedImage:blob")] == FRAMES
    for view in ("front", "mirror_left", "mirror_right"):
        measured = ("/world/camera/image/tracked/" + view + "/measured", "Points2D:positions")
        assert rows[measured] == FRAMES, sorted(rows)
        assert rows[("/world/camera/image/tracked/" + view + "/tracks",
                     "LineStrips2D:strips")] >= FRAMES - 1


def test_process_report_splits_per_frame_from_fixed_costs(processed):
    """report.json ``timing``: ms/frame of each stage's parts and the fixed seconds add up to
    the run's wall time, and the long-take speed is the frame period over the per-frame cost."""
    t = json.loads((processed / "report.json").read_text())["timing"]
    assert t["frames"] == FRAMES and t["rate_hz"] == pytest.approx(30.0, rel=1e-3)
    per = t["per_frame_ms"]
    assert {"read", "core", "write"} <= set(per["tracking"])
    assert {"core", "write"} <= set(per["reconstruction"]) and "core" in per["animation"]
    parts = sum(v for stage in ("tracking", "reconstruction", "animation")
                for v in per[stage].values())
    assert per["total"] == pytest.approx(parts, abs=0.01)
    assert {"outputs.open", "reconstruction.planes", "animation.model",
            "animation.glb"} <= set(t["fixed_s"])
    assert "startup" not in t["fixed_s"]    # cli.main in this process: pytest's start-up
    assert t["fixed_total_s"] == pytest.approx(sum(t["fixed_s"].values()), abs=0.02)
    assert t["wall_s"] == pytest.approx(t["fixed_total_s"] + FRAMES * per["total"] / 1000,
                                        abs=0.01)
    assert t["steady_x_real_time"] == pytest.approx(1000 / 30.0 / per["total"], rel=1e-3)
    assert t["x_real_time"] == pytest.approx(FRAMES / 30.0 / t["wall_s"], abs=2e-3)
