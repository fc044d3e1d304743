"""The glTF export of an animated face passes the Khronos glTF validator with no errors, and its
morph targets with their weights animation reproduce the captured frames.

The validator is the npm package ``gltf-validator`` installed by ``make gltf-validator`` into
tools/gltf-validator/node_modules (``make test`` depends on it); it has no command-line binary,
so the test runs ``node tools/gltf-validator/validate.js FILE``.
"""
from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pygltflib
import pytest

from conftest import REPO
from facecap_animator.animator import Animator
from facecap_animator.attach import attach_markers
from facecap_animator.export_gltf import HEAD_TO_GLTF, ExportError, export_glb
from facecap_animator.export_obj import INDEX_NAME, export_obj_sequence
from facecap_animator.face_model import generic_model, read_mesh
from facecap_common.session import AnimationConfig
from facecap_common.stages import FacialMotion
from facecap_sim.capture import Simulator
from facecap_sim.config import SimConfig

VALIDATOR = REPO / "tools" / "gltf-validator"
FRAMES = 40


@pytest.fixture(scope="module")
def capture():
    """Face meshes of 40 frames of the rig's ground-truth facial motion, blinking."""
    sim = Simulator(SimConfig(frames=FRAMES))
    head = sim.rig.head
    names, regions = sim.rig.marker_names, sim.rig.marker_regions
    neutral = np.full((len(names), 3), np.nan)
    neutral[: head.n] = head.neutral / 1000
    model = generic_model()
    an = Animator(model, attach_markers(model, neutral, regions, names),
                  AnimationConfig(blink_period_s=0.5))
    frames, stamps = [], []
    for i in range(FRAMES):
        xyz = neutral.copy()
        xyz[: head.n] += sim.motion.displacement(i / sim.fps) / 1000
        mesh = an.update(FacialMotion(i, sim.stamp_ns(i), xyz, neutral))
        frames.append(mesh.vertices_m)
        stamps.append(mesh.stamp_ns)
    return model, np.array(frames), np.array(stamps)


def _validate(path) -> dict:
    node = shutil.which("node")
    if node is None or not (VALIDATOR / "node_modules" / "gltf-validator").exists():
        pytest.fail("the glTF validator is not installed: run `make gltf-validator` "
                    "(needs node and npm)")
    out = subprocess.run([node, str(VALIDATOR / "validate.js"), str(path)], capture_output=True,
                         text=True, timeout=120, check=True)
    return json.loads(out.stdout.splitlines()[0])


def test_exported_glb_passes_the_khronos_validator(capture, tmp_path):
    model, frames, stamps = capture
    path = tmp_path / "face.glb"
    summary = export_glb(path, model, frames, stamps)
    report = _validate(path)
    assert report["numErrors"] == 0, report["messages"]
    assert report["info"]["animationCount"] == 1
    assert report["info"]["hasMorphTargets"] and summary["morph_targets"] > 0
    assert report["numWarnings"] == 0, report
    assert summary["max_error_m"] <= 5e-5


def test_morph_targets_and_weights_reproduce_the_frames(capture, tmp_path):
    model, frames, stamps = capture
    path = tmp_path / "face.glb"
    export_glb(path, model, frames, stamps)
    gltf = pygltflib.GLTF2().load_binary(str(path))
    blob = gltf.binary_blob()

    def read(i, comps):
        a = gltf.accessors[i]
        v = gltf.bufferViews[a.bufferView]
        return np.frombuffer(blob, np.float32, a.count * comps,
                             v.byteOffset + (a.byteOffset or 0)).reshape(a.count, comps)

    prim = gltf.meshes[0].primitives[0]
    base = read(prim.attributes.POSITION, 3)
    targets = np.stack([read(t["POSITION"] if isinstance(t, dict) else t.POSITION, 3)
                        for t in prim.targets])
    sampler = gltf.animations[0].samplers[0]
    times = read(sampler.input, 1)[:, 0]
    weights = read(sampler.output, 1).reshape(len(times), len(targets))
    np.testing.assert_allclose(times, (stamps - stamps[0]) * 1e-9, atol=1e-6)
    rebuilt = (base + np.einsum("fk,kvc->fvc", weights, targets)) @ HEAD_TO_GLTF.T
    assert np.abs(rebuilt - frames).max() < 1e-4
    # the face is up (+y) and looks along +z in glTF
    nose = base[model.landmarks["nose_tip"]]
    chin = base[model.landmarks["chin"]]
    assert nose[2] > 0.09 and chin[1] < nose[1]


def test_glb_export_refuses_bad_frames(capture, tmp_path):
    model, frames, stamps = capture
    with pytest.raises(ExportError, match="shape"):
        export_glb(tmp_path / "x.glb", model, frames[:, :10], stamps)
    with pytest.raises(ExportError, match="increase"):
        export_glb(tmp_path / "x.glb", model, frames[:3], stamps[[0, 2, 1]])


def test_animate_sequence_matches_the_frames(capture):
    from facecap_animator.animator import animate_sequence
    model, frames, stamps = capture
    sim = Simulator(SimConfig(frames=5))
    head = sim.rig.head
    neutral = np.full((len(sim.rig.marker_names), 3), np.nan)
    neutral[: head.n] = head.neutral / 1000
    motions = []
    for i in range(5):
        xyz = neutral.copy()
        xyz[: head.n] += sim.motion.displacement(i / sim.fps) / 1000
        motions.append(FacialMotion(i, sim.stamp_ns(i), xyz, neutral))
    V, st, att = animate_sequence(motions, sim.rig.marker_regions, sim.rig.marker_names,
                                  AnimationConfig(blink_period_s=0.5))
    np.testing.assert_allclose(V, frames[:5], atol=1e-12)
    np.testing.assert_array_equal(st, stamps[:5])


def test_obj_sequence(capture, tmp_path):
    model, frames, stamps = capture
    paths = export_obj_sequence(tmp_path / "obj", model, frames[:3], stamps[:3], head_frame=True)
    assert [p.name for p in paths] == ["face_000000.obj", "face_000001.obj", "face_000002.obj"]
    V, T = read_mesh(paths[2])
    np.testing.assert_allclose(V, frames[2], atol=1e-6)
    np.testing.assert_array_equal(T, model.triangles)
    rows = (tmp_path / "obj" / INDEX_NAME).read_text().splitlines()
    assert rows[0] == "frame,stamp_ns,file" and rows[3].endswith(",face_000002.obj")
