"""Session file: the documented example loads; every malformed case is refused with one line
naming the key and the problem (DESIGN.md, issue 2 item 3)."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from facecap_common.camera import CameraIntrinsics
from facecap_common.errors import SessionError
from facecap_common.session import VIEWS, load_session, parse_session

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "session.example.yaml"


@pytest.fixture
def example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def test_example_loads_with_every_section():
    s = load_session(EXAMPLE)
    assert s.name == "example-rig"
    assert s.camera.width == 720 and s.camera.K[0, 0] == 800.0
    assert s.rigid_markers == ("ear_l_upper", "ear_l_lower", "ear_r_upper", "ear_r_lower")
    assert s.rulers[0].length_mm == 40.0
    assert s.source.uri == str(EXAMPLE.parent / "capture.mkv")  # relative to the file
    init = s.initial_positions()
    assert init.shape == (len(VIEWS), len(s.markers), 2)
    i = s.marker_index("lip_contour_05")
    assert np.allclose(init[0, i], (361.0, 322.0)) and np.isnan(init[1, i]).all()
    assert tuple(s.marker_colours()[0]) == (0xd0, 0x20, 0x20)
    assert list(s.rigid_indices()) == [2, 3, 4, 5]


@pytest.mark.parametrize("uri,expected", [("0", "0"), (2, "2"), ("/dev/video1", "/dev/video1"),
                                          ("clips/take1.mkv", "{dir}/clips/take1.mkv")])
def test_source_uri_devices_stay_devices_and_files_are_relative(tmp_path, example, uri, expected):
    example["source"] = {"uri": uri}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(example))
    assert load_session(tmp_path / "s.yaml").source.uri == expected.format(dir=tmp_path)


def test_round_trip_through_to_dict(example):
    s = parse_session(example)
    again = parse_session(yaml.safe_load(yaml.safe_dump(s.to_dict())))
    assert again.marker_names == s.marker_names
    assert np.array_equal(again.camera.K, s.camera.K)
    assert again.tracker == s.tracker and again.rulers == s.rulers


def test_camera_info_file_is_resolved_relative_to_the_session(tmp_path, example):
    CameraIntrinsics.from_focal(720, 480, 810, 805, 360, 240, D=[0.1, 0, 0, 0, 0]).save(
        tmp_path / "cam.yaml")
    cam = {"camera_info": "cam.yaml"}
    example["camera"] = cam
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(example))
    s = load_session(tmp_path / "s.yaml")
    assert s.camera.K[0, 0] == 810 and s.camera.D[0] == 0.1
    assert s.camera_info_path == tmp_path / "cam.yaml"


def _set(d, path, value):
    keys = path.split("/")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d[k]
    last = keys[-1]
    if value is _DELETE:
        del d[int(last) if isinstance(d, list) else last]
    elif isinstance(d, list):
        d[int(last)] = value
    else:
        d[last] = value


_DELETE = object()

# (edit path, new value, text the one-line error must contain)
MALFORMED = [
    ("facecap_session", 7, "facecap_session: unsupported format version 7"),
    ("facecap_session", _DELETE, "facecap_session: missing"),
    ("trackr", {}, "trackr: unknown key (did you mean 'tracker'?)"),
    ("camera/fx", -3.0, "camera.fx: must be > 0"),
    ("camera/width", "wide", "camera.width: expected an integer"),
    ("camera/cy", _DELETE, "camera.cy: missing"),
    ("camera/distortion", [0.1, 0.2], "camera.distortion: expected a list of 4, 5, 8, 12 or 14"),
    ("camera/camera_info", "nowhere.yaml", "camera.width: give either camera_info or inline"),
    ("views/front", _DELETE, "views.front: missing"),
    ("views/mirror_left", {"polygon": [[0, 0], [1, 1]]}, "views.mirror_left.polygon: expected"),
    ("views/mirror_up", {"polygon": [[0, 0], [9, 0], [9, 9]]}, "views.mirror_up: unknown key"),
    ("markers", [], "markers: expected a non-empty list"),
    ("markers/0/colour", "blu", "markers[0] (lip_contour_00).colour: expected '#rrggbb'"),
    ("markers/0/colour", [300, 0, 0], "markers[0] (lip_contour_00).colour"),
    ("markers/1/region", "lowerlip", "did you mean 'lower_lip'?"),
    ("markers/1/name", "lip_contour_00", "markers[1] (lip_contour_00).name: duplicate"),
    ("markers/0/initial/front", [900.0, 10.0], "initial.front: (900.0, 10.0) lies outside"),
    ("markers/0/initial/front", [1.0], "initial.front: expected [x, y] pixels"),
    ("markers/0/initial", {}, "initial: the marker must be placed in at least one view"),
    ("markers/0/initial/side", [1.0, 2.0], "initial.side: unknown key"),
    ("head/rigid_markers", ["ear_l_upper", "ear_l_lower"], "head.rigid_markers: need at least 3"),
    ("head/rigid_markers/3", "ear_x", "head.rigid_markers[3]: no marker named 'ear_x'"),
    ("rulers/0/length_mm", 0, "rulers[0].length_mm: must be > 0"),
    ("rulers/0/markers", ["ruler_left"], "rulers[0].markers: expected two distinct"),
    ("source/rate", "fast", "source.rate: expected realtime, max or a rate in Hz"),
    ("source/loop", "yes", "source.loop: expected true or false"),
    ("tracker/alpha", "high", "tracker.alpha: expected a number"),
    ("tracker/search_window_px", 7.5, "tracker.search_window_px: expected an integer"),
    ("tracker/sigma_base", 1.0, "tracker.sigma_base: unknown key (did you mean 'sigma_base_px'?)"),
]


@pytest.mark.parametrize("path,value,message", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_session_is_refused_naming_the_key(tmp_path, example, path, value, message):
    bad = copy.deepcopy(example)
    _set(bad, path, value)
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(bad))
    with pytest.raises(SessionError) as e:
        load_session(f)
    text = str(e.value)
    assert "\n" not in text
    assert text.startswith(str(f) + ": ")
    assert message in text


@pytest.mark.parametrize("content,message", [
    ("", "file is empty"),
    ("facecap_session: [1,\n  name: x\n", "not valid YAML (line"),
    ("- just\n- a list\n", "expected a mapping, got list"),
])
def test_unparseable_files(tmp_path, content, message):
    f = tmp_path / "s.yaml"
    f.write_text(content)
    with pytest.raises(SessionError, match=r".*") as e:
        load_session(f)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_binary_file_and_directory_are_refused(tmp_path, example):
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(SessionError, match=r"bin\.yaml: session file is not a text \(UTF-8\) file"):
        load_session(tmp_path / "bin.yaml")
    with pytest.raises(SessionError, match="is a directory"):
        load_session(tmp_path)
    (tmp_path / "cam.yaml").write_bytes(b"\xff\xfe\x00garbage")
    example["camera"] = {"camera_info": "cam.yaml"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(example))
    with pytest.raises(SessionError, match="camera_info file is not a text"):
        load_session(tmp_path / "s.yaml")


def test_missing_file_and_missing_camera_info(tmp_path, example):
    with pytest.raises(SessionError, match="session file not found"):
        load_session(tmp_path / "nope.yaml")
    example["camera"] = {"camera_info": "missing.yaml"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(example))
    with pytest.raises(SessionError, match=r"camera\.camera_info: file not found"):
        load_session(tmp_path / "s.yaml")


def test_malformed_camera_info_file_names_its_key(tmp_path, example):
    (tmp_path / "cam.yaml").write_text("image_width: 720\nimage_height: 480\n"
                                       "camera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n")
    example["camera"] = {"camera_info": "cam.yaml"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(example))
    with pytest.raises(SessionError, match=r"camera_matrix: expected 9 numbers, got 2"):
        load_session(tmp_path / "s.yaml")


def test_check_session_verb(tmp_path, example, capsys):
    from facecap_bringup.cli import main

    assert main(["check-session", str(EXAMPLE)]) == 0
    assert "8 markers" in capsys.readouterr().out
    example["markers"][0]["colour"] = "blu"
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(example))
    assert main(["check-session", str(tmp_path / "bad.yaml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "colour" in err


@pytest.mark.parametrize("model, D, accepted", [
    ("plumb_bob", [0.1, -0.02, 0.001, 0.0, 0.003], True),
    ("rational_polynomial", [0.1, -0.02, 0.001, 0.0, 0.003, 0.0, 0.0, 0.0], True),
    ("rational_polynomial", [0.1, -0.02, 0.001, 0.0, 0.003, 0.2, 0.0, 0.0], False),
    ("equidistant", [0.0, 0.0, 0.0, 0.0], True),
    ("equidistant", [0.05, -0.01, 0.0, 0.0], False),
])
def test_a_lens_model_facecap_does_not_model_is_refused(tmp_path, example, model, D, accepted):
    """facecap undistorts with the plumb_bob model everywhere: a fisheye calibration, or
    rational_polynomial terms k4-k6, are refused in one line naming the problem instead of being
    read as plumb_bob (their zero forms are plumb_bob and pass); a CameraInfo message the same."""
    from facecap_common.camera import unsupported_distortion
    cam = CameraIntrinsics.from_focal(720, 480, 810, 805, 360, 240).to_camera_info_dict()
    cam["distortion_model"] = model
    cam["distortion_coefficients"] = {"rows": 1, "cols": len(D), "data": D}
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump(cam))
    example["camera"] = {"camera_info": "cam.yaml"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(example))
    if accepted:
        assert load_session(tmp_path / "s.yaml").camera.D[0] == D[0]
        assert unsupported_distortion(model, D) is None
        return
    with pytest.raises(SessionError) as e:
        load_session(tmp_path / "s.yaml")
    message = str(e.value)
    assert "cam.yaml.distortion_model" in message and "not supported" in message
    assert "plumb_bob" in message and "\n" not in message
    pytest.importorskip("sensor_msgs.msg")
    from sensor_msgs.msg import CameraInfo
    from facecap_common.wire.camera_info import camera_info_from_msg
    msg = CameraInfo(width=720, height=480, distortion_model=model, d=[float(v) for v in D],
                     k=[810.0, 0, 360, 0, 805, 240, 0, 0, 1])
    with pytest.raises(ValueError, match="not supported"):
        camera_info_from_msg(msg)


def test_inline_distortion_past_k3_is_refused(example):
    """The session's inline camera is plumb_bob: 8 coefficients with k4-k6 set are refused,
    with them zero accepted."""
    example["camera"]["distortion"] = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert parse_session(example).camera.D[0] == 0.1
    example["camera"]["distortion"] = [0.1, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0]
    with pytest.raises(SessionError, match=r"camera\.distortion: distortion coefficients past k3"):
        parse_session(example)
