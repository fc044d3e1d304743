"""The rerun view (issue 9, part 3): ``facecap view`` (the viewer node) and ``facecap launch
--rerun-rrd``, read back with ``rerun.chunk.RrdReader``.

A take with every stage topic (``facecap process`` on the sample: its ``capture.mcap``) is replayed
by the player into ``facecap view --rrd``; the test waits on the viewer's /diagnostics until it
received every message of the bag, stops it with SIGINT and checks the recording against the bag
message by message: frames, each view's points by status, tracks, 3D points, head, mirrors, mesh,
blendshape weights, and that a marker the tracker lost is gone from its view at that stamp. The
launch test runs the sample graph with ``--rerun-rrd`` and ``--record`` and compares the .rrd to
the recorded bag. ``--connect`` and ``--serve`` stream to a headless ``rerun --save``.
"""
from __future__ import annotations

import re
import signal
import socket
import subprocess
import time
import urllib.request
from collections import defaultdict

import numpy as np
import pytest

from conftest import REPO, console_script
from output_lines import OutputLines
from facecap_bringup.cli import main as facecap
from facecap_bringup.viewer_node import DEFAULT_BLENDSHAPES
from facecap_common.session import VIEWS

SAMPLE = REPO / "bags" / "sample.mcap"
SESSION = REPO / "bags" / "sample.session.yaml"
FRAMES = 30                     # of the sample processed into the take
N_MARKERS = 57                  # markers of the sample session
VIEWER = "/facecap/viewer"
#: the topics of the take the viewer shows (relative to /facecap)
SHOWN = ("image_raw/compressed", "markers_2d", "markers_3d", "head_pose", "mirrors",
         "face_mesh/vertices", "blendshapes")
FINAL = re.compile(r"viewer: logged (\d+) images \((\d+) dropped\), .* \((\d+) dropped, "
                   r"(\d+) refused\) to")


# ------------------------------------------------------------------------------ helpers
class Diagnostics:
    """The newest /diagnostics values of each node (by its fully qualified name)."""

    def __init__(self, ros_node):
        from diagnostic_msgs.msg import DiagnosticArray

        from facecap_common.wire.diagnostics import status_values

        self.latest: dict[str, dict[str, str]] = {}
        self.history: dict[str, list[dict[str, str]]] = defaultdict(list)

        def on_msg(msg) -> None:
            for name, values in status_values(msg).items():
                self.latest[name.split(":")[0]] = values
                self.history[name.split(":")[0]].append(values)
        ros_node.create_subscription(DiagnosticArray, "/diagnostics", on_msg, 50)

    def settled(self, node: str, since: int) -> bool:
        """Two statuses of ``node`` after its ``since``-th with the same ``received`` counts and
        nothing queued: what its inputs delivered is handled (a publisher that has exited has
        nothing more in flight; images may be lost to DDS on a busy machine: newest wins)."""
        h = self.history[node][since:]
        received = [{k: v for k, v in x.items() if k.startswith("received")} for x in h[-2:]]
        return len(h) >= 2 and received[0] == received[1] and h[-1].get("queued") == "0"

    def counts(self) -> str:
        """The count values of every node, one line each (failure messages)."""
        return "\n".join(f"{node}: " + ", ".join(f"{k}={v}" for k, v in values.items()
                                                 if v.lstrip("-").isdigit())
                         for node, values in sorted(self.latest.items()))

    def get(self, node: str, key: str, default=-1) -> int:
        return int(float(self.latest.get(node, {}).get(key, default)))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _col(batch, name):
    import pyarrow as pa

    col = batch.column(name)
    return (col.cast(pa.int64()) if pa.types.is_timestamp(col.type) else col).to_pylist()


def read_rrd(path) -> dict:
    """{entity: {"rows": {column: rows}, "stamp": {component: [stamps]}, component: [values]}}
    of the component columns (``Points2D:positions`` ...) of every chunk, in stamp order."""
    from rerun.chunk import RrdReader

    out: dict = defaultdict(lambda: {"rows": defaultdict(int), "stamp": defaultdict(list),
                                     "values": defaultdict(list)})
    for chunk in RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        e = out[chunk.entity_path]
        stamps = _col(batch, "stamp") if "stamp" in batch.schema.names else \
            [None] * batch.num_rows
        for name in batch.schema.names:
            if ":" not in name:
                continue
            e["rows"][name] += batch.num_rows
            e["stamp"][name] += stamps
            e["values"][name] += _col(batch, name)
    return out


def by_stamp(entity: dict, component: str) -> dict:
    return dict(zip(entity["stamp"][component], entity["values"][component]))


def _stop_viewer(processes, p, lines: OutputLines) -> dict[str, int]:
    """SIGINT, exit 0, nothing refused; the counts of its last line: ``images``,
    ``images_dropped``, ``dropped`` (the other topics') and what it logged of each kind."""
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=30) == 0, lines.text()
    return _final(lines.wait_for(FINAL.pattern, 5))


def _final(m: re.Match) -> dict[str, int]:
    assert m.group(4) == "0", m.group(0)           # nothing refused
    logged = {k: int(n) for n, k in re.findall(r"(\d+) (\w+)", m.group(0).split("), ", 1)[1])}
    return {**logged, "images": int(m.group(1)), "images_dropped": int(m.group(2)),
            "dropped": int(m.group(3))}


def _play(processes, bag, topics) -> subprocess.Popen:
    return processes.start(console_script("player"), "--ros-args", "-p", f"bag:={bag}",
                           "-p", "topics:=[" + ",".join(topics) + "]",
                           "-p", "wait_for_subscribers:=1", stderr=subprocess.STDOUT)


# ------------------------------------------------------------------------------ a take
@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """``facecap process`` on the first FRAMES frames of the sample: a bag of every stage topic,
    and what it holds (message counts, the markers_2d, the 3D markers, the weights)."""
    from facecap_common.bag import BagReader
    from facecap_common.wire.blendshapes import blendshapes_from_msg
    from facecap_common.wire.markers import markers_2d_from_msg, markers_3d_stage_from_msg

    out = tmp_path_factory.mktemp("take")
    assert facecap(["process", str(SAMPLE), "--out", str(out), "--max-frames", str(FRAMES),
                    "--quiet"]) == 0
    bag = out / "capture.mcap"
    reader = BagReader(bag)
    counts = {t.removeprefix("/facecap/"): n for t, n in reader.message_counts().items()}
    m2 = [markers_2d_from_msg(msg, N_MARKERS) for _, msg, *_ in
          reader.messages(topics=["/facecap/markers_2d"])]
    m3 = [markers_3d_stage_from_msg(msg, N_MARKERS) for _, msg, *_ in
          reader.messages(topics=["/facecap/markers_3d"])]
    shapes = [blendshapes_from_msg(msg) for _, msg, *_ in
              reader.messages(topics=["/facecap/blendshapes"])]
    return {"bag": bag, "counts": counts, "m2": m2, "m3": m3, "shapes": shapes}


def test_view_logs_a_replayed_take_and_clears_lost_markers(take, tmp_path, processes, ros_node):
    from facecap_animator.face_model import generic_model

    counts = take["counts"]
    assert all(counts.get(t) for t in SHOWN), counts
    diag = Diagnostics(ros_node)
    rrd = tmp_path / "view.rrd"
    p = processes.start(console_script("facecap"), "view", "--session", SESSION, "--rrd", rrd,
                        stderr=subprocess.STDOUT)
    lines = OutputLines(p.stdout)
    lines.wait_for(r"\[facecap\.viewer\]: .* logging 57 markers", 60)
    player = _play(processes, take["bag"], [f"/facecap/{t}" for t in SHOWN])
    assert player.wait(timeout=60) == 0, player.stdout.read()
    since = len(diag.history[VIEWER])

    def delivered() -> bool:   # every stage message of the bag reached the viewer, handled
        return all(diag.get(VIEWER, f"received {t}") == counts[t] for t in SHOWN[1:]) \
            and diag.settled(VIEWER, since)
    assert ros_node.spin_until(delivered, 30), (diag.counts(), counts)
    images = diag.get(VIEWER, "received image_raw/compressed")
    final = _stop_viewer(processes, p, lines)
    assert final["dropped"] == 0         # the stage topics' queue is deep enough for a take
    assert "Traceback" not in lines.text()

    r = read_rrd(rrd)
    assert final["images"] + final["images_dropped"] == images > 0
    assert r["/world/camera/image"]["rows"]["EncodedImage:blob"] == final["images"]
    # each view, each status: the points of the bag's message at its stamp, or a Clear
    m2 = take["m2"]
    assert len(m2) == FRAMES
    for v, view in enumerate(VIEWS):
        for status in (0, 1):            # MarkerStatus.MEASURED, PREDICTED
            e = r[f"/world/camera/image/tracked/{view}/{'measured predicted'.split()[status]}"]
            ids, uv = by_stamp(e, "Points2D:class_ids"), by_stamp(e, "Points2D:positions")
            cleared = set(e["stamp"]["Clear:is_recursive"])
            for m in m2:
                (want,) = np.nonzero(m.status[v] == status)
                if not len(want):
                    assert m.stamp_ns in cleared and m.stamp_ns not in ids
                    continue
                assert ids[m.stamp_ns] == want.tolist()
                np.testing.assert_allclose(uv[m.stamp_ns], m.uv[v, want], atol=1e-3)
        tracks = r[f"/world/camera/image/tracked/{view}/tracks"]["rows"]
        assert tracks["LineStrips2D:strips"] + tracks["Clear:is_recursive"] == FRAMES
    # a marker the tracker lost (tracked, then LOST) is in no entity of its view at that stamp
    lost = 0
    for prev, m in zip(m2, m2[1:]):
        for v, k in np.argwhere(prev.tracked & ~m.tracked):
            for status in ("measured", "predicted"):
                e = r[f"/world/camera/image/tracked/{VIEWS[v]}/{status}"]
                assert k not in by_stamp(e, "Points2D:class_ids").get(m.stamp_ns, [])
            lost += 1
    assert lost > 0, "the take has no lost marker to check"
    # 3D markers (the finite ones, ids = marker index), the head, the mirrors
    e = r["/world/tracked_3d"]
    pts, cleared = by_stamp(e, "Points3D:class_ids"), set(e["stamp"]["Clear:is_recursive"])
    for m in take["m3"]:
        ok = np.isfinite(m.xyz_m).all(axis=1)
        assert pts[m.stamp_ns] == np.nonzero(ok)[0].tolist() if ok.any() else \
            m.stamp_ns in cleared
    assert r["/world/tracked_head"]["rows"]["Transform3D:translation"] == counts["head_pose"]
    assert len(r["/world/mirrors"]["values"]["LineStrips3D:strips"][-1]) == 2
    # the face: the model's triangles once, the vertices of every frame
    mesh = r["/face/mesh"]
    assert mesh["rows"]["Mesh3D:vertex_positions"] == counts["face_mesh/vertices"]
    assert len(mesh["values"]["Mesh3D:triangle_indices"][0]) == len(generic_model().triangles)
    # the plotted weights are the bag's
    for name in DEFAULT_BLENDSHAPES:
        plotted = by_stamp(r[f"/blendshapes/{name}"], "Scalars:scalars")
        assert len(plotted) == counts["blendshapes"]
        for b in take["shapes"]:
            assert plotted[b.stamp_ns] == [pytest.approx(b.weights[b.names.index(name)])]


# ------------------------------------------------------------------------------ the graph
def test_launch_rerun_rrd_views_the_graph_as_the_recorder_records_it(tmp_path, processes,
                                                                     ros_node):
    from facecap_common.bag import BagReader

    diag = Diagnostics(ros_node)
    rrd, bag = tmp_path / "graph.rrd", tmp_path / "graph.mcap"
    # as the demo: the tracker takes every frame (live it takes the newest: on 2 busy cores
    # fewer frames than the plane estimate needs), so every stage has output to show
    params = tmp_path / "params.yaml"
    params.write_text("/facecap/tracker:\n  ros__parameters: {queue_depth: 100}\n")
    p = processes.start(console_script("facecap"), "launch", "--session", SESSION, "--source",
                        SAMPLE, "--run-dir", tmp_path / "run", "--rerun-rrd", rrd,
                        "--record", bag, "--params-file", params, stderr=subprocess.STDOUT)
    out = OutputLines(p.stdout)
    up = out.wait_for(r"every node is up: (.*)$", 90).group(1)
    assert "viewer (pid" in up and "recorder (pid" in up
    out.wait_for(rf"rerun view into {re.escape(str(rrd))}$", 5)
    out.wait_for(r"frame_source finished \(exit code 0\)", 90)

    def done() -> bool:
        """Each stage handled all of its input and the viewer received all of their output."""
        g = lambda node, key: diag.get(f"/facecap/{node}", key)  # noqa: E731
        tracked = g("tracker", "frames_published")
        idle = {n: g(n, "frames_received") == g(n, "frames_published") + g(n, "frames_dropped")
                + g(n, "frames_refused") for n in ("tracker", "reconstructor", "animator")}
        return (all(idle.values()) and tracked > 0
                and g("reconstructor", "frames_received") == tracked
                and g("animator", "frames_received") == g("reconstructor", "frames_published")
                and diag.get(VIEWER, "received markers_2d") == tracked
                and diag.get(VIEWER, "received markers_3d") ==
                g("reconstructor", "frames_published")
                and diag.get(VIEWER, "received blendshapes") == g("animator", "frames_published")
                and diag.get(VIEWER, "queued") == 0)   # (the frames came before: the source
    # exits once its subscribers acknowledged its last frame)
    assert ros_node.spin_until(done, 120), out.text() + "\n" + diag.counts()
    assert diag.get("/facecap/animator", "frames_published") > 0, diag.latest
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=60) == 0, out.text()
    m = out.wait_for(r"\[viewer\] " + FINAL.pattern, 5)
    final = _final(m)
    images, images_dropped = final["images"], final["images_dropped"]
    assert final["dropped"] == 0, out.text()
    out.join()
    assert "facecap launch: stopped" in out.lines

    counts = {t.removeprefix("/facecap/"): n for t, n in BagReader(bag).message_counts().items()}
    r = read_rrd(rrd)
    assert counts["image_raw/compressed"] == 75
    assert r["/world/camera/image"]["rows"]["EncodedImage:blob"] == images
    # frames the viewer did not take in time are lost for it (reliable keep-last 5, as for any
    # image subscriber) or dropped by its worker (counted): newest wins, the graph never waits
    assert images > 0 and images + images_dropped <= 75, m.group(0)
    assert counts["markers_2d"] > 0 and counts["blendshapes"] > 0, counts
    for view in VIEWS:
        e = r[f"/world/camera/image/tracked/{view}/measured"]["rows"]
        assert e["Points2D:positions"] + e["Clear:is_recursive"] == counts["markers_2d"]
    assert r["/world/tracked_3d"]["rows"]["Points3D:positions"] + \
        r["/world/tracked_3d"]["rows"]["Clear:is_recursive"] == counts["markers_3d"]
    assert r["/world/tracked_head"]["rows"]["Transform3D:translation"] == counts["head_pose"]
    assert r["/face/mesh"]["rows"]["Mesh3D:vertex_positions"] == counts["face_mesh/vertices"]
    assert r["/blendshapes/jawOpen"]["rows"]["Scalars:scalars"] == counts["blendshapes"]
    assert "/world/mirrors" in r


# ------------------------------------------------------------------------------ live sinks
def _view_the_sample(processes, ros_node, *view_args) -> tuple[OutputLines, dict]:
    """``facecap view`` with ``view_args`` while the player replays the sample (images and
    ground truth); stopped with SIGINT once it handled what came. Its lines, its last line's
    counts."""
    diag = Diagnostics(ros_node)
    p = processes.start(console_script("facecap"), "view", "--session", SESSION, *view_args,
                        stderr=subprocess.STDOUT)
    lines = OutputLines(p.stdout)
    lines.wait_for(r"\[facecap\.viewer\]: .* logging 57 markers", 60)
    topics = ["/facecap/image_raw/compressed", "/facecap/ground_truth/markers_2d"]
    player = _play(processes, SAMPLE, topics)
    assert player.wait(timeout=60) == 0
    since = len(diag.history[VIEWER])
    assert ros_node.spin_until(lambda: diag.settled(VIEWER, since), 30), diag.counts()
    final = _stop_viewer(processes, p, lines)
    assert final["images"] > 0 and final["truth_markers_2d"] > 0, final
    return lines, final


def _rows_arrive(path, entity: str, column: str, n: int, timeout: float) -> bool:
    """Whether the .rrd another process writes holds ``n`` rows of ``column`` within
    ``timeout`` (read again and again: a message being written is not readable yet)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if read_rrd(path)[entity]["rows"][column] >= n:
                return True
        except Exception:  # noqa: BLE001 - a file half written
            pass
        time.sleep(0.2)    # polling a file: nothing to wait on
    return False


def _saved(r: dict, final: dict) -> None:
    """What the viewer logged is what the other end saved."""
    assert r["/world/camera/image"]["rows"]["EncodedImage:blob"] == final["images"]
    assert r["/world/camera/image/truth/front/measured"]["rows"]["Points2D:positions"] == \
        final["truth_markers_2d"]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")   # the server was interrupted
def test_view_connects_to_a_running_viewer(tmp_path, processes, ros_node):
    port, saved = _free_port(), tmp_path / "received.rrd"
    # a headless rerun that listens for SDKs and saves what it receives
    server = processes.start(console_script("rerun"), "--port", port, "--save", saved,
                             env={**processes.env, "RERUN_APP_ONLY": "true"},
                             stderr=subprocess.STDOUT)
    slines = OutputLines(server.stdout)
    slines.wait_for(rf"Listening for gRPC connections on .*:{port}", 30)
    lines, final = _view_the_sample(processes, ros_node, "--connect",
                                    f"rerun+http://127.0.0.1:{port}/proxy")
    # the viewer flushed its stream before it exited; the server writes it out on its own
    # time and keeps listening (Ctrl-C ends it): wait for the frames in its file
    assert _rows_arrive(saved, "/world/camera/image", "EncodedImage:blob", final["images"], 30)
    server.send_signal(signal.SIGINT)
    server.wait(timeout=10)
    _saved(read_rrd(saved), final)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")   # saved as the stream ended
def test_view_serves_the_web_viewer_and_its_stream(tmp_path, processes, ros_node):
    grpc, web, saved = _free_port(), _free_port(), tmp_path / "served.rrd"
    diag = Diagnostics(ros_node)
    p = processes.start(console_script("facecap"), "view", "--session", SESSION, "--serve",
                        "--port", grpc, "--web-port", web, stderr=subprocess.STDOUT)
    lines = OutputLines(p.stdout)
    url = lines.wait_for(r"open the web viewer at (\S+)", 60).group(1)
    assert url == f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
    with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
        assert page.status == 200 and b"<html" in page.read(4096).lower()
    # a headless client of the gRPC server saves the stream it is given
    client = processes.start(console_script("rerun"), f"rerun+http://127.0.0.1:{grpc}/proxy",
                             "--save", saved, "--port", _free_port(),
                             env={**processes.env, "RERUN_APP_ONLY": "true"},
                             stderr=subprocess.STDOUT)
    clines = OutputLines(client.stdout)
    clines.wait_for("Saving incoming log stream", 30)
    player = _play(processes, SAMPLE, ["/facecap/image_raw/compressed"])
    assert player.wait(timeout=60) == 0
    since = len(diag.history[VIEWER])
    assert ros_node.spin_until(lambda: diag.settled(VIEWER, since), 30), diag.counts()
    final = _stop_viewer(processes, p, lines)
    clines.wait_for("File saved to", 30)
    # rerun prints that line before its writer has flushed the file's last bytes: the client's
    # exit is what says the file is complete
    client.send_signal(signal.SIGINT)
    assert client.wait(timeout=30) is not None
    r = read_rrd(saved)
    assert r["/world/camera/image"]["rows"]["EncodedImage:blob"] == final["images"] > 0


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("case", ["no_session", "existing_rrd", "spawn_headless", "bad_url",
                                  "launch_spawn_headless", "launch_existing_rrd"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, case):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    existing = tmp_path / "old.rrd"
    existing.write_bytes(b"x")
    argv = {"no_session": ["view", "--session", str(tmp_path / "none.yaml")],
            "existing_rrd": ["view", "--session", str(SESSION), "--rrd", str(existing)],
            "spawn_headless": ["view", "--session", str(SESSION), "--spawn"],
            "bad_url": ["view", "--session", str(SESSION), "--connect", "127.0.0.1:9876"],
            "launch_spawn_headless": ["launch", "--session", str(SESSION), "--rerun",
                                      "--run-dir", str(tmp_path / "run")],
            "launch_existing_rrd": ["launch", "--session", str(SESSION), "--rerun-rrd",
                                    str(existing), "--run-dir", str(tmp_path / "run")]}[case]
    assert facecap(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"facecap {argv[0]}: error: "), err
    want = {"no_session": "none.yaml", "existing_rrd": "--force", "spawn_headless": "DISPLAY",
            "bad_url": "rerun+http://", "launch_spawn_headless": "--serve",
            "launch_existing_rrd": "--force"}[case]
    assert want in err
    assert existing.read_bytes() == b"x" and not (tmp_path / "run").exists()


def test_view_without_session_takes_the_running_graphs(tmp_path, processes, ros_node):
    """``facecap view`` next to a running graph asks a stage node for its session parameter."""
    diag = Diagnostics(ros_node)
    stage = processes.start(console_script("animator"), "--ros-args", "-p",
                            f"session:={SESSION}", stderr=subprocess.STDOUT)
    OutputLines(stage.stdout).wait_for(r"animating model", 60)
    rrd = tmp_path / "view.rrd"
    p = processes.start(console_script("facecap"), "view", "--rrd", rrd,
                        stderr=subprocess.STDOUT)
    lines = OutputLines(p.stdout)
    lines.wait_for(r"\[facecap\.viewer\]: sim-seed0: logging 57 markers", 60)
    # spinning (its diagnostics timer runs): a SIGINT now closes the recording
    assert ros_node.spin_until(lambda: diag.get(VIEWER, "queued") == 0, 30), diag.counts()
    final = _stop_viewer(processes, p, lines)
    assert final["images"] == final["images_dropped"] == final["dropped"] == 0
    assert read_rrd(rrd)["/world/camera"]["rows"]["Pinhole:resolution"] == 1


def test_view_without_session_and_no_graph_is_one_line(tmp_path, capsys, monkeypatch, domain_id):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))        # a domain of this test's own
    assert facecap(["view", "--rrd", str(tmp_path / "v.rrd")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("facecap view: error: --session not "
                                                         "given and no running facecap graph")
    assert not (tmp_path / "v.rrd").exists()
