"""The ROS packaging cannot rot: colcon sees six ament_python packages and builds the workspace,
and a node executable installed by colcon runs from the install tree (issue 2 item 2)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import REPO

PACKAGES = ["facecap_animator", "facecap_bringup", "facecap_common", "facecap_geometry",
            "facecap_sim", "facecap_tracker"]
COLCON = Path(sys.executable).parent / "colcon"


def _colcon(*args, cwd, tmp):
    return subprocess.run([str(COLCON), "--log-base", str(tmp / "log"), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_colcon_lists_every_package_as_ament_python(tmp_path):
    r = _colcon("list", cwd=REPO / "ros_ws", tmp=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = sorted(line.split("\t") for line in r.stdout.strip().splitlines())
    # an invalid maintainer e-mail makes colcon silently treat a package as plain python
    assert [(name, kind) for name, _, kind in rows] == \
        [(p, "(ros.ament_python)") for p in PACKAGES]


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("colcon")
    r = _colcon("build", "--build-base", str(tmp / "build"), "--install-base",
                str(tmp / "install"), cwd=REPO / "ros_ws", tmp=tmp)
    assert r.returncode == 0, r.stdout + r.stderr
    return tmp / "install"


def test_colcon_build_installs_packages_and_executables(colcon_install):
    for p in PACKAGES:
        assert (colcon_install / p / "share" / p / "package.xml").exists()
        assert (colcon_install / p / "share" / "ament_index" / "resource_index" / "packages"
                / p).exists()
    assert (colcon_install / "facecap_tracker" / "lib" / "facecap_tracker" / "frame_source").exists()
    assert (colcon_install / "facecap_bringup" / "lib" / "facecap_bringup" / "facecap").exists()


def _install_env(install: Path, ros_env: dict) -> dict:
    env = dict(ros_env)
    site = [str(p) for p in sorted(install.glob("*/lib/python3*/site-packages"))]
    env["PYTHONPATH"] = os.pathsep.join(site + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(
        [str(install / p) for p in PACKAGES] + [sys.prefix])
    return env


def test_installed_frame_source_runs_from_the_install_tree(colcon_install, ros_env, tmp_path):
    env = _install_env(colcon_install, ros_env)
    where = subprocess.run([sys.executable, "-c", "import facecap_tracker; "
                            "print(facecap_tracker.__file__)"], env=env, capture_output=True,
                           text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    assert where.stdout.strip().startswith(str(colcon_install)), where.stdout

    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:04d}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
    exe = colcon_install / "facecap_tracker" / "lib" / "facecap_tracker" / "frame_source"
    r = subprocess.run([str(exe), "--ros-args", "-p", f"source:={folder}", "-p", "rate:=max"],
                       env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr


def test_shipped_parameter_files_use_declared_parameters_of_the_right_type():
    """ros_ws/config/*.params.yaml: rclpy ignores unknown keys silently, so check them here."""
    import dataclasses

    import yaml

    from facecap_tracker.frame_source_node import FrameSourceParams, SessionParam

    declared = {f.name: f.default for cls in (FrameSourceParams, SessionParam)
                for f in dataclasses.fields(cls)}
    files = sorted((REPO / "ros_ws" / "config").glob("frame_source*.params.yaml"))
    assert files
    for path in files:
        params = yaml.safe_load(path.read_text())["/**"]["ros__parameters"]
        for key, value in params.items():
            assert key in declared, f"{path.name}: '{key}' is not a frame_source parameter"
            assert type(value) is type(declared[key]), f"{path.name}: '{key}' has type " \
                f"{type(value).__name__}, the node declares {type(declared[key]).__name__}"


def test_the_camera_parameter_file_reaches_the_node(ros_env):
    """No camera here: the node must have taken source=/dev/video0 from the file and refused it
    with one line."""
    from conftest import console_script

    r = subprocess.run([str(console_script("frame_source")), "--ros-args", "--params-file",
                        str(REPO / "ros_ws" / "config" / "frame_source.params.yaml")],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode != 0
    assert r.stderr.strip().count("\n") == 0 and "/dev/video0" in r.stderr, r.stderr
