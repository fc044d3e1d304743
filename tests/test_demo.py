"""`facecap demo` (what `make demo` runs) end to end on a short capture: separate processes over
DDS, and every output readable by an independent reader."""
from __future__ import annotations

import json
import subprocess

import numpy as np

from conftest import console_script

FRAMES = 12


def test_demo_writes_a_complete_recording(tmp_path, ros_env):
    out = tmp_path / "out"
    r = subprocess.run([str(console_script("facecap")), "demo", "--out", str(out), "--frames",
                        str(FRAMES)], env=ros_env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_video"] == summary["frames_recorded"] == FRAMES
    assert summary["camera_info_recorded"] == FRAMES and summary["stamps_increasing"]
    assert 0 < summary["hop_latency_ms"]["p50"] < 200
    for f in ("sim/capture.mkv", "sim/session.yaml", "sim/ground_truth.npz", "capture.mcap",
              "facecap.rrd"):
        assert (out / f).stat().st_size > 0, f

    # the bag, read by rosbags with only its embedded schemas (rosbag2 compatibility)
    from rosbags.highlevel import AnyReader

    with AnyReader([out / "capture.mcap"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/facecap/image_raw/compressed"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    assert len(msgs) == FRAMES and msgs[0].format.startswith("bgr8; jpeg")

    # the rerun recording: one image and one set of truth points per frame
    from rerun.chunk import RrdReader

    rows = {}
    for chunk in RrdReader(str(out / "facecap.rrd")).stream().filter(
            content="/world/**").to_chunks():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            rows[name] = rows.get(name, 0) + batch.num_rows
    assert rows.get("EncodedImage:blob") == FRAMES
    assert rows.get("Points3D:positions") == FRAMES
    truth = np.load(out / "sim" / "ground_truth.npz")
    assert truth["markers_3d_m"].shape[0] == FRAMES


def test_demo_refuses_a_malformed_domain_id_before_rendering(tmp_path, ros_env):
    env = dict(ros_env, ROS_DOMAIN_ID="abc")
    r = subprocess.run([str(console_script("facecap")), "demo", "--out", str(tmp_path / "o")],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == "facecap demo: error: ROS_DOMAIN_ID='abc': expected an integer 0..232"
    assert not (tmp_path / "o").exists()
