"""Rig presets (`facecap sim --rig`): each renders self-consistent truth, and their mirror views
differ clearly.

Tolerances:
    CENTROID_PX       colour-blob centroid vs projected truth (the self-test bound)   0.5 px
    VIEW_ANGLE_DEG    mean mirror viewing angle vs the preset's design angle         6 deg
    ANGLE_GAP_DEG     the presets' mean mirror viewing angles differ by at least      20 deg
    POLYGON_MARGIN_PX a visible marker lies this far inside its view's polygon       2 px
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from facecap_sim.capture import Simulator, session_dict, simulate
from facecap_sim.config import RIG_PRESETS, ArtefactConfig, SimConfig
from facecap_sim.selftest import CENTROID_TOLERANCE_PX, check_centroids
from facecap_common.session import VIEWS, load_session, parse_session

FRAMES = 45                     # the self-test checks frames 0 and 40
MOVING_FRAME = 40
DESIGN_ANGLE_DEG = {"triple24": 62.0, "profile90": 90.0}
VIEW_ANGLE_DEG = 6.0
ANGLE_GAP_DEG = 20.0
POLYGON_MARGIN_PX = 2.0


def _cfg(rig: str, frames: int = FRAMES) -> SimConfig:
    return SimConfig(frames=frames, seed=0, rig=RIG_PRESETS[rig],
                     artefacts=ArtefactConfig().clean())


@pytest.fixture(scope="module")
def captures():
    """{rig name: (ground truth arrays, session)} over frames 0..44 of each preset, in the
    layout of ground_truth.npz; truth only (no rendering), so it is fast."""
    out = {}
    for name in RIG_PRESETS:
        sim = Simulator(_cfg(name))
        truths = [sim.truth(i) for i in range(FRAMES)]
        rig = sim.rig
        gt = {"uv": np.stack([t.uv for t in truths]),
              "visible": np.stack([t.visible for t in truths]),
              "view_angle_deg": np.stack([t.view_angle for t in truths]),
              "head_R": np.stack([t.R for t in truths]),
              "head_t_m": np.stack([t.t for t in truths]) / 1000.0,
              "mirror_planes": np.array([np.append(m.u, m.d / 1000.0) for m in rig.mirrors]),
              "marker_names": np.array(rig.marker_names),
              "marker_regions": np.array(rig.marker_regions),
              "views": np.array(VIEWS), "rig_name": np.array(rig.cfg.name)}
        session = parse_session(session_dict(sim, truths[0], camera_info_name=None))
        out[name] = (gt, session)
    return out


def mirror_view_angles(gt: dict) -> np.ndarray:
    """(F, 2) angle (deg) between the face's frontal direction and the direction from the head
    to each mirror's virtual camera (the camera centre reflected in the mirror plane, 2 d u),
    from the ground truth alone."""
    u, d = gt["mirror_planes"][:, :3], gt["mirror_planes"][:, 3]
    virtual = 2.0 * d[:, None] * u                                   # (2, 3) metres
    to_cam = virtual[None] - gt["head_t_m"][:, None]                  # (F, 2, 3)
    to_cam /= np.linalg.norm(to_cam, axis=2, keepdims=True)
    frontal = -gt["head_R"][:, :, 2]                                  # head -z in the camera
    return np.degrees(np.arccos(np.einsum("fi,fki->fk", frontal, to_cam)))


def test_presets_are_named():
    assert set(RIG_PRESETS) >= {"triple24", "profile90"}
    for name, rig in RIG_PRESETS.items():
        assert rig.name == name


@pytest.mark.parametrize("rig", sorted(RIG_PRESETS))
@pytest.mark.parametrize("frame", [0, MOVING_FRAME])
def test_self_test_passes(rig, frame):
    report = check_centroids(_cfg(rig), frame)
    assert not np.isnan(report.error_px).any()
    assert report.error_px.size >= 0.6 * report.visible, (report.error_px.size, report.visible)
    assert report.worst_px < CENTROID_TOLERANCE_PX, report.worst_px


def test_mirror_views_differ_clearly_between_presets(captures):
    means = {}
    for name, (gt, _) in captures.items():
        angles = mirror_view_angles(gt)
        means[name] = angles.mean()
        assert abs(means[name] - DESIGN_ANGLE_DEG[name]) < VIEW_ANGLE_DEG, (name, means[name])
    assert means["profile90"] - means["triple24"] > ANGLE_GAP_DEG, means
    face = {n: ~np.isin(gt["marker_regions"], ("ear", "ruler")) for n, (gt, _) in
            captures.items()}
    marker_angle = {n: gt["view_angle_deg"][:, 1:, face[n]][gt["visible"][:, 1:, face[n]]].mean()
                    for n, (gt, _) in captures.items()}
    # the markers the mirrors see are seen more obliquely on the near-profile rig, too
    assert marker_angle["profile90"] > marker_angle["triple24"] + 5.0, marker_angle


@pytest.mark.parametrize("rig", sorted(RIG_PRESETS))
def test_ruler_and_ears_are_seen_where_geometry_needs_them(captures, rig):
    """Scale (paper 4.1): in every frame each mirror sees, with the front view, both ends of at
    least one of the session's rulers. Head pose (4.2): every ear marker is seen in the front
    and at least one mirror."""
    gt, session = captures[rig]
    names = list(gt["marker_names"])
    vis = gt["visible"]                                               # (F, 3, N)
    for v in (1, 2):
        ok = np.zeros(len(vis), bool)
        for ruler in session.rulers:
            a, b = (names.index(n) for n in ruler.markers)
            ok |= vis[:, 0, a] & vis[:, 0, b] & vis[:, v, a] & vis[:, v, b]
        assert ok.all(), f"{rig}: view {v} lacks a full ruler in frames {np.flatnonzero(~ok)}"
    ears = gt["marker_regions"] == "ear"
    seen = vis[:, 0, ears] & (vis[:, 1, ears] | vis[:, 2, ears])
    assert seen.all(), f"{rig}: ear markers not seen in front + a mirror"


@pytest.mark.parametrize("rig", sorted(RIG_PRESETS))
def test_visible_markers_lie_inside_their_view_polygon(captures, rig):
    gt, session = captures[rig]
    for v, view in enumerate(gt["views"]):
        poly = session.views[str(view)].astype(np.float32)
        f, i = np.nonzero(gt["visible"][:, v])
        inside = [cv2.pointPolygonTest(poly, (float(x), float(y)), True)
                  for x, y in gt["uv"][f, v, i]]
        assert min(inside) > POLYGON_MARGIN_PX, (rig, str(view), min(inside))
    # the mirror views do not reach into the front view
    front = session.views["front"]
    assert session.views["mirror_left"][:, 0].max() <= front[:, 0].min() + 1
    assert session.views["mirror_right"][:, 0].min() >= front[:, 0].max() - 1


def test_profile_rig_is_deterministic_and_its_palette_configurable(tmp_path):
    cfg = _cfg("profile90", frames=2)
    simulate(cfg, tmp_path / "a")
    simulate(cfg, tmp_path / "b")
    assert (tmp_path / "a" / "ground_truth.npz").read_bytes() == \
        (tmp_path / "b" / "ground_truth.npz").read_bytes()
    palette = ((255, 0, 0), (0, 255, 255))
    simulate(replace(cfg, rig=replace(cfg.rig, marker_palette_bgr=palette)), tmp_path / "c")
    colours = load_session(tmp_path / "c" / "session.yaml").marker_colours()   # RGB
    assert {tuple(c) for c in colours} == {(0, 0, 255), (255, 255, 0)}


def test_verb_chooses_the_rig(tmp_path, capsys):
    from facecap_bringup.cli import main

    assert main(["sim", "--out", str(tmp_path), "--rig", "profile90", "--frames", "1",
                 "--clean"]) == 0
    assert "rig profile90" in capsys.readouterr().out
    gt = np.load(tmp_path / "ground_truth.npz")
    assert str(gt["rig_name"]) == "profile90"
    assert mirror_view_angles(dict(gt)).mean() > 80.0
    with pytest.raises(SystemExit):
        main(["sim", "--out", str(tmp_path / "x"), "--rig", "nope", "--frames", "1"])


def test_verb_refuses_to_overwrite_without_force(tmp_path, capsys):
    from facecap_bringup.cli import main

    mine = tmp_path / "session.yaml"
    mine.write_text("my own session\n")
    assert main(["sim", "--out", str(tmp_path), "--frames", "1", "--clean"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "session.yaml" in err and str(tmp_path) in err, err
    assert "--force" in err, err
    assert mine.read_text() == "my own session\n"
    assert not (tmp_path / "capture.mkv").exists()
    # a bag that would be overwritten counts too, also outside --out
    bag = tmp_path / "elsewhere" / "take.mcap"
    bag.parent.mkdir()
    bag.write_bytes(b"not yours")
    assert main(["sim", "--out", str(tmp_path / "fresh"), "--frames", "1", "--clean",
                 "--bag", str(bag)]) == 2
    assert str(bag) in capsys.readouterr().err and bag.read_bytes() == b"not yours"
    assert main(["sim", "--out", str(tmp_path), "--frames", "1", "--clean", "--force"]) == 0
    assert mine.read_text().startswith("# facecap session")
