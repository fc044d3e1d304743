"""`facecap demo` (what `make demo` runs) end to end: the sample bag through the whole graph of
separate processes over DDS, every stage recorded, the offline files written and readable by
independent readers."""
from __future__ import annotations

import json
import subprocess

from conftest import console_script

FRAMES = 45      # past the 30 plane frames: the reconstructor answers live frames too


def test_demo_runs_the_graph_and_writes_every_output(tmp_path, ros_env):
    out = tmp_path / "out"
    r = subprocess.run([str(console_script("facecap")), "demo", "--out", str(out), "--frames",
                        str(FRAMES)], env=ros_env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Traceback" not in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["frames_played"] == s["frames_recorded"] == FRAMES
    for stage in ("tracker", "reconstructor", "animator"):
        assert s["hops"][stage]["frames"] > FRAMES // 2, s["hops"]
    assert s["hops"]["tracker"]["latency_ms_p50"] > 0
    # the 3D markers against the bag's ground truth (a loaded 2-core machine may drop frames,
    # not accuracy)
    assert s["accuracy_3d_mm"]["rms"] < 5.0 and s["accuracy_3d_mm"]["frames"] > FRAMES // 2
    for f in ("capture.mcap", "markers_2d.csv", "markers_3d.csv", "head_pose.csv",
              "blendshapes.csv", "markers.c3d", "face.glb", "facecap.rrd", "session.yaml"):
        assert (out / f).stat().st_size > 0, f

    # the bag, read by rosbags with only its embedded schemas (rosbag2 compatibility)
    from rosbags.highlevel import AnyReader

    with AnyReader([out / "capture.mcap"]) as reader:
        counts = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
    assert counts["/facecap/image_raw/compressed"] == FRAMES
    assert counts["/facecap/markers_3d"] == s["hops"]["reconstructor"]["frames"]

    # the C3D, read back by ezc3d
    import ezc3d
    c3d = ezc3d.c3d(str(out / "markers.c3d"))
    assert c3d["data"]["points"].shape[2] == s["hops"]["reconstructor"]["frames"]

    # the rerun recording: the images and every stage's entities
    from rerun.chunk import RrdReader

    entities = set()
    rows = {}
    for chunk in RrdReader(str(out / "facecap.rrd")).stream().to_chunks():
        entities.add(chunk.entity_path)
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            rows[name] = rows.get(name, 0) + batch.num_rows
    assert rows.get("EncodedImage:blob") == FRAMES
    assert {"/world/camera/image/tracked/front/measured", "/world/tracked_3d",
            "/face/mesh", "/blendshapes/jawOpen"} <= entities, sorted(entities)


def test_demo_refuses_a_malformed_domain_id_before_starting(tmp_path, ros_env):
    env = dict(ros_env, ROS_DOMAIN_ID="abc")
    r = subprocess.run([str(console_script("facecap")), "demo", "--out", str(tmp_path / "o")],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == "facecap demo: error: ROS_DOMAIN_ID='abc': expected an integer 0..232"
    assert not (tmp_path / "o").exists()
