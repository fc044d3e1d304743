"""The YAML loader's limits (issue 10 item 1): hostile session / camera_info files are refused with
one short line, fast and in bounded memory, instead of hanging, exhausting memory or tracing back.
Timings are recorded in docs/robustness.md; the bounds here are generous on purpose."""
from __future__ import annotations

import copy
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from facecap_common.camera import CameraIntrinsics
from facecap_common.errors import SessionError
from facecap_common.session import load_session
from facecap_common.yamlfile import MAX_NESTING, MAX_QUOTE_CHARS, MAX_YAML_BYTES, read_yaml

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "docs" / "session.example.yaml"
# A refusal must be quick even on a loaded 2-core machine (the unguarded loader took minutes).
GENEROUS_S = 5.0
# Longest acceptable error line: path + key + a value shortened to MAX_QUOTE_CHARS.
MAX_LINE = 400


def laughs(levels: int = 9, width: int = 9) -> str:
    """A "billion laughs" alias bomb: ``width ** levels`` strings once expanded."""
    lines = ["l0: &l0 [" + ", ".join(['"lol"'] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


@pytest.fixture
def example() -> dict:
    return yaml.safe_load(EXAMPLE.read_text())


def refused(path: Path, *fragments: str) -> str:
    t0 = time.monotonic()
    with pytest.raises(SessionError) as e:
        load_session(path)
    elapsed = time.monotonic() - t0
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < MAX_LINE, msg
    assert str(path) in msg
    for fragment in fragments:
        assert fragment in msg, msg
    assert elapsed < GENEROUS_S, f"{elapsed:.1f} s"
    return msg


def test_billion_laughs_under_name_is_refused_fast_in_bounded_memory(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(laughs() + "facecap_session: 1\nname: *l8\n")
    # in a child with a 1 GB address-space cap: the unguarded loader reached 1.9 GB
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30));"
            "from facecap_common.session import load_session\n"
            "from facecap_common.errors import SessionError\n"
            f"try: load_session({str(path)!r})\n"
            "except SessionError as e: print(e); sys.exit(2)\n")
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "alias" in r.stdout and "bomb.yaml" in r.stdout
    assert time.monotonic() - t0 < 30  # includes the interpreter and numpy/cv2 imports
    refused(path, "alias bomb")


def test_bomb_under_a_number_is_refused_with_a_short_message(tmp_path, example):
    # few enough laughs to pass the expansion limit: the value reaches the validator
    levels = ["&l0 [" + ", ".join(['"lol"'] * 9) + "]"]
    levels += [f"&l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, 5)]
    example["tracker"] = {"alpha": "BOMB"}
    text = yaml.safe_dump(example).replace("alpha: BOMB", f"alpha: [{', '.join(levels)}]")
    path = tmp_path / "s.yaml"
    path.write_text(text)
    msg = refused(path, "tracker.alpha")
    assert "..." in msg


def test_recursive_alias_is_refused(tmp_path, example):
    text = yaml.safe_dump(example).replace("name: example-rig", "name: &r [*r]")
    path = tmp_path / "s.yaml"
    path.write_text(text)
    refused(path, "recursive alias")


def test_deep_nesting_is_one_line(tmp_path):
    path = tmp_path / "deep.yaml"
    path.write_text("facecap_session: 1\nname: " + "[" * 100_000 + "]" * 100_000 + "\n")
    msg = refused(path)
    # libyaml's own limit (1000 levels) may speak before the loader's MAX_NESTING
    assert f"nested deeper than {MAX_NESTING}" in msg or "maximum nesting depth" in msg, msg


def test_nesting_past_the_limit_is_refused_by_either_loader(tmp_path):
    from facecap_common.yamlfile import LimitedSafeLoader, YamlLimitError
    text = "x: " + "[" * (MAX_NESTING + 1) + "]" * (MAX_NESTING + 1)
    with pytest.raises(SessionError, match=f"nested deeper than {MAX_NESTING}"):
        read_yaml(_write(tmp_path / "n.yaml", text), "file")
    with pytest.raises(YamlLimitError, match=f"nested deeper than {MAX_NESTING}"):
        yaml.load(text, Loader=LimitedSafeLoader)  # noqa: S506 - the pure-Python fallback


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_nesting_within_the_limit_loads(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("x: " + "[" * (MAX_NESTING - 1) + "]" * (MAX_NESTING - 1) + "\n")
    assert read_yaml(path, "file")["x"] is not None


def test_duplicate_key_is_named_with_its_line(tmp_path, example):
    text = yaml.safe_dump(example).replace("  fx: 800.0\n", "  fx: 800.0\n  fx: 900.0\n", 1)
    assert text.count("fx:") == 2
    path = tmp_path / "s.yaml"
    path.write_text(text)
    line = text.splitlines().index("  fx: 900.0") + 1
    refused(path, "duplicate key 'fx'", f"line {line}")


def test_duplicate_key_in_camera_info_is_refused(tmp_path):
    path = tmp_path / "cam.yaml"
    CameraIntrinsics.from_focal(720, 480, 800, 800, 360, 240).save(path)
    path.write_text(path.read_text().replace("image_width: 720\n",
                                             "image_width: 720\nimage_width: 640\n"))
    with pytest.raises(SessionError, match="duplicate key 'image_width'"):
        CameraIntrinsics.load(path)


def test_merge_keys_and_plain_aliases_still_load(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text("base: &b {a: 1, b: 2}\nx:\n  <<: *b\n  b: 3\ny: *b\n")
    assert read_yaml(path, "file") == {"base": {"a": 1, "b": 2}, "x": {"a": 1, "b": 3},
                                       "y": {"a": 1, "b": 2}}


def test_big_file_is_refused_before_parsing(tmp_path):
    path = tmp_path / "big.yaml"
    with open(path, "w") as f:
        f.write("facecap_session: 1\nname: '")
        f.write("x" * (MAX_YAML_BYTES + 10))
        f.write("'\n")
    refused(path, "larger than")


def test_name_must_be_a_string(tmp_path, example):
    example["name"] = [1, 2, 3]
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(example))
    refused(path, "name: expected a non-empty string")


def test_long_values_are_shortened_in_messages(tmp_path, example):
    example["markers"][0]["region"] = "q" * 100_000
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(example))
    msg = refused(path, "region")
    assert "q" * (MAX_QUOTE_CHARS + 10) not in msg


def test_unknown_huge_key_is_shortened(tmp_path, example):
    example["k" * 50_000] = 1
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(example))
    refused(path, "unknown key")


def test_three_hundred_markers_load_fast(tmp_path, example):
    markers = []
    for i in range(300):
        m = copy.deepcopy(example["markers"][i % len(example["markers"])])
        if i >= len(example["markers"]):
            m["name"] = f"extra_{i:03d}"
        markers.append(m)
    example["markers"] = markers
    path = tmp_path / "s300.yaml"
    path.write_text(yaml.safe_dump(example))
    t0 = time.monotonic()
    s = load_session(path)
    assert len(s.markers) == 300
    assert time.monotonic() - t0 < GENEROUS_S  # ~0.2 s measured (docs/robustness.md)


def test_limits_leave_memory_bounded_in_this_process(tmp_path):
    """The bomb is refused while composing: nothing big is ever built."""
    path = tmp_path / "bomb.yaml"
    path.write_text(laughs(levels=12) + "x: *l11\n")
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(SessionError, match="alias bomb"):
        read_yaml(path, "parameter file")
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 200


@pytest.mark.parametrize("text,problem", [
    (laughs() + "x: *l8\n", "alias bomb"),
    ("name: &r [*r]\n", "recursive alias"),
    ("a: 1\nb: {fx: 1, fx: 2}\n", "duplicate key 'fx'"),
])
def test_pure_python_fallback_has_the_same_limits(text, problem):
    from facecap_common.yamlfile import LimitedSafeLoader, YamlLimitError
    with pytest.raises(YamlLimitError, match=problem):
        yaml.load(text, Loader=LimitedSafeLoader)  # noqa: S506 - SafeConstructor with limits
