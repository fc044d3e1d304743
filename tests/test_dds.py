"""The Fast DDS profile choice (facecap_common.dds) and that node processes really run with it."""
from __future__ import annotations

import re
import time
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from conftest import console_script
from facecap_common.dds import ENV_CHOICE, PROFILE_ENV_VARS, ensure_dds_profile, shipped_profile
from facecap_common.errors import FacecapError

MIN_SEGMENT = 64 * 1024 * 1024
NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


@pytest.fixture
def env(monkeypatch):
    """os.environ without any profile choice (restored by monkeypatch)."""
    for var in (ENV_CHOICE, *PROFILE_ENV_VARS):
        monkeypatch.delenv(var, raising=False)
    import os
    return os.environ


def test_unset_uses_the_shipped_profile(env):
    path = ensure_dds_profile()
    assert path == shipped_profile() and path.is_file()
    assert [env[v] for v in PROFILE_ENV_VARS] == [str(path)] * 2


def test_default_sets_nothing(env, monkeypatch):
    monkeypatch.setenv(ENV_CHOICE, "default")
    assert ensure_dds_profile() is None
    assert not any(v in env for v in PROFILE_ENV_VARS)


def test_a_path_is_used(env, monkeypatch, tmp_path):
    mine = tmp_path / "mine.xml"
    mine.write_text(shipped_profile().read_text())
    monkeypatch.setenv(ENV_CHOICE, str(mine))
    assert ensure_dds_profile() == mine
    assert [env[v] for v in PROFILE_ENV_VARS] == [str(mine)] * 2


def test_a_missing_path_is_one_line(env, monkeypatch, tmp_path):
    missing = tmp_path / "nothere.xml"
    monkeypatch.setenv(ENV_CHOICE, str(missing))
    with pytest.raises(FacecapError) as e:
        ensure_dds_profile()
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{ENV_CHOICE}={missing}: no such Fast DDS profile")
    assert not any(v in env for v in PROFILE_ENV_VARS)


@pytest.mark.parametrize("content", ["<dds><profiles>", "not xml at all", ""])
def test_malformed_xml_is_refused(env, monkeypatch, tmp_path, content):
    bad = tmp_path / "bad.xml"
    bad.write_text(content)
    monkeypatch.setenv(ENV_CHOICE, str(bad))
    with pytest.raises(FacecapError) as e:
        ensure_dds_profile()
    msg = str(e.value)
    assert "\n" not in msg and str(bad) in msg and "not a valid Fast DDS XML profile" in msg
    assert not any(v in env for v in PROFILE_ENV_VARS)


def test_malformed_preset_profile_is_refused(env, monkeypatch, tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<dds>")
    monkeypatch.setenv("FASTRTPS_DEFAULT_PROFILES_FILE", str(bad))
    with pytest.raises(FacecapError, match="FASTRTPS_DEFAULT_PROFILES_FILE=.*not a valid"):
        ensure_dds_profile()


@pytest.mark.parametrize("var", PROFILE_ENV_VARS)
def test_a_preset_profile_file_wins(env, monkeypatch, tmp_path, var):
    mine = tmp_path / "user.xml"
    mine.write_text("<dds/>")
    monkeypatch.setenv(var, str(mine))
    monkeypatch.setenv(ENV_CHOICE, "default")   # ignored: the user's file wins
    assert ensure_dds_profile() == mine
    assert env[var] == str(mine)
    assert all(v == var or v not in env for v in PROFILE_ENV_VARS)


def test_shipped_profile_declares_big_shm_segments_and_udp():
    root = ET.parse(shipped_profile()).getroot()
    descriptors = {d.findtext("f:transport_id", namespaces=NS): d
                   for d in root.iterfind(".//f:transport_descriptor", NS)}
    kinds = {d.findtext("f:type", namespaces=NS): d for d in descriptors.values()}
    assert set(kinds) >= {"SHM", "UDPv4"}
    assert int(kinds["SHM"].findtext("f:segment_size", namespaces=NS)) >= MIN_SEGMENT
    (participant,) = root.iterfind(".//f:participant", NS)
    assert participant.get("is_default_profile") == "true"
    used = [t.text for t in participant.iterfind(".//f:userTransports/f:transport_id", NS)]
    assert sorted(used) == sorted(descriptors)
    assert participant.findtext(".//f:useBuiltinTransports", namespaces=NS) == "false"


def _largest_segment(pid: int) -> int | None:
    """Size of the largest Fast DDS shared-memory segment (not a port) the process maps."""
    sizes = []
    try:
        maps = open(f"/proc/{pid}/maps").read()
    except OSError:
        return None
    for line in maps.splitlines():
        m = re.match(r"([0-9a-f]+)-([0-9a-f]+) .* /dev/shm/fastrtps_(?!port)\S+$", line)
        if m:
            sizes.append(int(m.group(2), 16) - int(m.group(1), 16))
    return max(sizes) if sizes else None


@pytest.mark.parametrize("choice, big", [(None, True), ("default", False)])
def test_a_node_process_runs_with_the_profile(processes, tmp_path, choice, big):
    """The segment a frame_source process maps is the profile's 64 MiB (Fast DDS's own ~0.5 MB
    with FACECAP_DDS_PROFILE=default)."""
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"f{i}.png"), np.full((8, 8, 3), i, np.uint8))
    env = {k: v for k, v in processes.env.items() if k not in (ENV_CHOICE, *PROFILE_ENV_VARS)}
    if choice:
        env[ENV_CHOICE] = choice
    p = processes.start(console_script("frame_source"), "--ros-args", "-p", f"source:={folder}",
                        "-p", "loop:=true", "-p", "rate:=5.0", env=env)
    deadline = time.monotonic() + 30
    size = None
    while size is None and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
        size = _largest_segment(p.pid)
    rc, _, err = processes.stop(p)
    assert size is not None, f"no Fast DDS shared-memory segment mapped (rc {rc})\n{err}"
    assert (size >= MIN_SEGMENT) == big, size
