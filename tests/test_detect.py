"""``facecap detect``: dot detection, labelling and mirror proposals against the rig's truth.

Frame 0 of every rig preset, rendered clean and with every artefact on (noise, interlace, JPEG,
glare; the occlusion is later in the take). Tolerances:

* clean frame: every visible marker's dot within 0.3 px of the truth (the issue's bound; the
  detector measures p95 ~0.1 px, max ~0.29 px on dots cut by a silhouette).
* artefact frame: JPEG (quality 85, 4:2:0 chroma) erases small dim dots in the mirrors and in
  shadow (their colour lives in the subsampled chroma; contrast drops from ~45 to ~10 DN, below
  the noise floor): a dot that is found must still be the right marker's (no swap) and within
  ARTEFACT_TOL_PX for 90 % of them (the centroid of a JPEG-smeared dot: measured p90 0.4-0.7 px,
  up to 1.3 px for the oblique 1-2 px wide dots of the near-profile mirrors, whose colour the
  2 x 2 chroma blocks smear to one side),
  and the shares of visible markers labelled must stay above the measured floor with a margin.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from facecap_bringup.cli import main as facecap
from facecap_common.session import VIEWS, load_session, parse_session
from facecap_sim.capture import Simulator, session_dict, session_text
from facecap_sim.config import RIG_PRESETS, SimConfig
from facecap_tracker.detect import (LABEL_GATE_PX, _fit_k, _k_design, _k_predict,
                                    _line_geometry, label_dots, labelled_initial,
                                    propose_mirrors)
from facecap_tracker.dots import ViewDots, detect_dots

CLEAN_TOL_PX = 0.3
#: A dot seen more obliquely than this is a sliver under a pixel wide (4 px x cos 80 deg), and
#: on the near-profile rig it lies on the face's silhouette, half hidden: its image centroid is
#: not its centre. Those are checked within EDGE_ON_TOL_PX (most) instead of CLEAN_TOL_PX.
EDGE_ON_DEG = 80.0
EDGE_ON_TOL_PX = 1.0
ARTEFACT_TOL_PX = 1.5
ARTEFACT_SHARE_WITHIN_TOL = 0.9
#: Least share of the visible markers labelled in the artefact frame, per view (measured: front
#: 0.91, mirrors 0.62-0.69 on both rigs; the JPEG loss above).
ARTEFACT_MIN_LABELLED = {"front": 0.85, "mirror_left": 0.55, "mirror_right": 0.55}
#: Proposal mode, clean frame: share of the visible mirror markers recovered (measured 1.00 on
#: triple24, 0.96 on profile90) and wrong proposals allowed (profile90's edge-on lips: an
#: occluded lip marker's line meets a visible neighbour's dot of its colour: 1 of 23).
PROPOSAL_MIN_RECOVERED = 0.9
PROPOSAL_MAX_WRONG_SHARE = 0.05

#: Score that splits real dots from silhouette fragments (ViewDots.score).
SCORE_SPLIT = 0.3

RIGS = sorted(RIG_PRESETS)
REPO = Path(__file__).resolve().parents[1]


class Capture:
    """Frame 0 of a rig, its truth and the session a user would write for it."""

    def __init__(self, rig: str, artefacts: bool, distortion: bool = False):
        cfg = SimConfig(frames=1, rig=RIG_PRESETS[rig], distortion=distortion)
        if not artefacts:
            cfg = replace(cfg, artefacts=cfg.artefacts.clean())
        self.sim = Simulator(cfg)
        self.truth = self.sim.truth(0)
        self.image = self.sim.image(0)
        self.session_data = session_dict(self.sim, self.truth, None, source_uri=None)
        self.session = parse_session(self.session_data)
        self.dots = detect_dots(self.image, self.session)

    def visible(self, v: int) -> np.ndarray:
        """(N,) visible in view v and not under the glare's white core."""
        return self.truth.visible[v] & ~self.truth.glare[v]


_CACHE: dict = {}


def capture(rig: str, artefacts: bool, distortion: bool = False) -> Capture:
    key = (rig, artefacts, distortion)
    if key not in _CACHE:
        _CACHE[key] = Capture(rig, artefacts, distortion)
    return _CACHE[key]


def nearest_truth(cap: Capture, v: int, uv: np.ndarray) -> np.ndarray:
    """(N,) index of the visible marker whose truth is nearest each position uv (N, 2)."""
    vis = cap.truth.visible[v]
    d = np.linalg.norm(uv[:, None] - cap.truth.uv[v][None], axis=2)
    d[:, ~vis] = np.inf
    return np.argmin(np.nan_to_num(d, nan=np.inf), axis=1)


# ------------------------------------------------------------------------------- detection
@pytest.mark.parametrize("rig", RIGS)
def test_clean_frame_every_visible_dot_within_0p3_px(rig):
    cap = capture(rig, artefacts=False)
    for v, view in enumerate(VIEWS):
        vd = cap.dots[view]
        vis = cap.visible(v)
        d = np.linalg.norm(cap.truth.uv[v][vis][:, None] - vd.uv[None], axis=2)
        same = cap.dots.marker_colour[vis][:, None] == vd.colour[None]
        err = np.where(same, d, np.inf).min(axis=1)
        edge_on = cap.truth.view_angle[v][vis] > EDGE_ON_DEG
        bad = ~edge_on & (err >= CLEAN_TOL_PX)
        assert not bad.any(), \
            f"{rig} {view}: {bad.sum()} of {vis.sum()} visible dots not within " \
            f"{CLEAN_TOL_PX} px (worst {err[~edge_on].max():.3f})"
        assert np.median(err) < 0.05
        face = err[~edge_on]
        print(f"{rig} clean {view}: {vis.sum()} visible, error p50 {np.median(face):.3f} "
              f"p95 {np.percentile(face, 95):.3f} max {face.max():.3f} px; {len(vd)} dots")
        if edge_on.any():
            print(f"{rig} {view}: {edge_on.sum()} edge-on dots, errors {np.round(err[edge_on], 2)}")
            assert np.mean(err[edge_on] < EDGE_ON_TOL_PX) >= 0.5


def test_dots_shapes_and_json():
    cap = capture(RIGS[0], artefacts=False)
    assert cap.dots.palette_rgb.shape[1] == 3 and cap.dots.palette_rgb.dtype == np.uint8
    assert cap.dots.marker_colour.shape == (len(cap.session.markers),)
    assert 2.0 < cap.dots.diameter_px < 8.0
    for view in VIEWS:
        vd = cap.dots[view]
        m = len(vd)
        assert vd.uv.shape == (m, 2) and vd.colour.shape == (m,) and vd.rgb.shape == (m, 3)
        assert vd.area.shape == (m,) and vd.score.shape == (m,)
        assert np.all((vd.score >= 0) & (vd.score <= 1)) and np.all(vd.area > 0)
        j = vd.to_json()
        assert len(j) == m and set(j[0]) == {"uv", "colour", "rgb", "area", "score"}
    doc = json.loads(json.dumps(cap.dots.to_json()))
    assert set(doc["views"]) == set(VIEWS) and len(doc["palette"]) == len(cap.dots.palette_rgb)
    lab = json.loads(json.dumps(label_dots(cap.dots, cap.session).to_json(cap.session)))
    assert len(lab) == len(cap.session.markers)
    front = lab[0]["views"]["front"]
    assert front["dot"] >= 0 and len(front["uv"]) == 2 and 0 <= front["confidence"] <= 1
    again = detect_dots(cap.image, cap.session)
    np.testing.assert_array_equal(again["front"].uv, cap.dots["front"].uv)


def test_no_dots_in_a_dotless_image():
    cap = capture(RIGS[0], artefacts=False)
    grey = np.full_like(cap.image, 128)
    assert all(len(d) == 0 for d in detect_dots(grey, cap.session).views.values())
    assert len(ViewDots.empty()) == 0
    with pytest.raises(ValueError, match="uint8"):
        detect_dots(cap.image.astype(np.float32), cap.session)


@pytest.mark.parametrize("rig", RIGS)
def test_glare_is_not_a_dot(rig):
    """The specular highlight is white: no dot is reported on its core or its halo unless a
    marker is really there."""
    cap = capture(rig, artefacts=True)
    centre = cap.sim._glare_centre(0)
    radius = 2.5 * cap.sim.cfg.artefacts.glare_radius_px            # core and halo
    vd = cap.dots["front"]
    near = np.linalg.norm(vd.uv - centre, axis=1) < radius
    truth = cap.truth.uv[0][cap.truth.visible[0]]
    real = np.linalg.norm(vd.uv[near][:, None] - truth[None], axis=2).min(axis=1) < 1.5 \
        if near.any() else np.zeros(0, bool)
    assert np.all(real), f"{rig}: {np.sum(~real)} dots reported on the glare"


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("artefacts", [False, True], ids=["clean", "artefacts"])
def test_score_separates_dots_from_silhouette_fragments(rig, artefacts):
    """Blobs away from every marker (JPEG colour fringes and thin structures on silhouettes)
    mostly score below SCORE_SPLIT, real dots mostly above (measured, pooled over the views:
    real 0.89-1.0, fragments 0.54-1.0 per view)."""
    cap = capture(rig, artefacts)
    real, fragment = [], []
    for v, view in enumerate(VIEWS):
        vd = cap.dots[view]
        truth = cap.truth.uv[v][cap.truth.visible[v]]
        near = np.linalg.norm(vd.uv[:, None] - truth[None], axis=2).min(axis=1) < 1.5
        real.append(vd.score[near])
        fragment.append(vd.score[~near])
    real, fragment = np.concatenate(real), np.concatenate(fragment)
    print(f"{rig} {'artefacts' if artefacts else 'clean'}: {len(real)} dots, "
          f"{np.mean(real >= SCORE_SPLIT):.2f} score >= {SCORE_SPLIT}; {len(fragment)} other "
          f"blobs, {np.mean(fragment < SCORE_SPLIT):.2f} below")
    assert np.mean(real >= SCORE_SPLIT) >= 0.85
    assert np.mean(fragment < SCORE_SPLIT) >= 0.65


# ------------------------------------------------------------------------------- labelling
@pytest.mark.parametrize("rig", RIGS)
def test_labelling_clean_frame_snaps_every_marker_without_swaps(rig):
    cap = capture(rig, artefacts=False)
    lab = label_dots(cap.dots, cap.session)
    given = cap.session.initial_positions()
    for v, view in enumerate(VIEWS):
        placed = np.isfinite(given[v, :, 0])
        vis = cap.visible(v)
        err = np.linalg.norm(lab.uv[v] - cap.truth.uv[v], axis=1)
        face_on = vis & placed & (cap.truth.view_angle[v] <= EDGE_ON_DEG)
        assert np.all(err[face_on] < CLEAN_TOL_PX), f"{rig} {view}: max {err[face_on].max():.3f}"
        labelled = np.flatnonzero(lab.dot[v] >= 0)
        assert np.all(nearest_truth(cap, v, lab.uv[v, labelled]) == labelled), "swap"
        assert np.all(lab.moved_px[v, labelled] <= LABEL_GATE_PX)
        assert np.all(lab.confidence[v, labelled] > 0.9)
        # the snap undoes the click error (~0.7 px)
        click = np.linalg.norm(given[v, labelled] - cap.truth.uv[v, labelled], axis=1)
        assert np.median(err[labelled]) < 0.2 * np.median(click)


@pytest.mark.parametrize("rig", RIGS)
def test_labelling_artefact_frame(rig):
    cap = capture(rig, artefacts=True)
    lab = label_dots(cap.dots, cap.session)
    for v, view in enumerate(VIEWS):
        vis = cap.visible(v)
        labelled = np.flatnonzero((lab.dot[v] >= 0) & vis)
        share = len(labelled) / vis.sum()
        assert share >= ARTEFACT_MIN_LABELLED[view], f"{rig} {view}: labelled {share:.2f}"
        assert np.all(nearest_truth(cap, v, lab.uv[v, labelled]) == labelled), \
            f"{rig} {view}: a marker took another marker's dot"
        err = np.linalg.norm(lab.uv[v, labelled] - cap.truth.uv[v, labelled], axis=1)
        print(f"{rig} artefacts {view}: labelled {share:.2f} of {vis.sum()} visible, error "
              f"p50 {np.median(err):.2f} p90 {np.percentile(err, 90):.2f} max {err.max():.2f} "
              f"px; {len(cap.dots[view])} dots, no swap")
        assert np.mean(err < ARTEFACT_TOL_PX) >= ARTEFACT_SHARE_WITHIN_TOL, \
            f"{rig} {view}: {np.mean(err < ARTEFACT_TOL_PX):.2f} within {ARTEFACT_TOL_PX} px"
        # a marker whose dot JPEG erased is reported, not snapped to something else
        assert set(lab.unmatched_markers(view)) >= set(
            np.flatnonzero(vis & np.isfinite(lab.given[v, :, 0]) & (lab.dot[v] < 0)))


def test_far_position_is_not_snapped():
    """A position further than the gate from every dot of its colour stays unmatched."""
    cap = capture(RIGS[0], artefacts=False)
    pos = cap.session.initial_positions()
    i = 0
    vd = cap.dots["front"]
    same = vd.uv[vd.colour == cap.dots.marker_colour[i]]
    # a point on the forehead's skin, away from every dot of the marker's colour
    grid = np.stack(np.meshgrid(np.arange(300, 420, 2.0), np.arange(60, 120, 2.0)), -1)
    grid = grid.reshape(-1, 2)
    far = grid[np.argmax(np.linalg.norm(grid[:, None] - same[None], axis=2).min(axis=1))]
    assert np.linalg.norm(same - far, axis=1).min() > 2 * LABEL_GATE_PX
    pos[0, i] = far
    lab = label_dots(cap.dots, cap.session, pos)
    assert lab.dot[0, i] == -1 and np.isnan(lab.uv[0, i, 0])
    assert i in lab.unmatched_markers("front")
    with pytest.raises(ValueError, match="positions"):
        label_dots(cap.dots, cap.session, pos[:, :3])


# -------------------------------------------------------------------------------- proposals
def front_only(cap: Capture):
    data = dict(cap.session_data)
    data["markers"] = [dict(m, initial={"front": m["initial"]["front"]})
                       for m in cap.session_data["markers"]]
    return parse_session(data)


@pytest.mark.parametrize("rig, distortion", [(r, False) for r in RIGS] + [(RIGS[-1], True)],
                         ids=RIGS + [f"{RIGS[-1]}-distortion"])
def test_proposal_recovers_mirror_labels(rig, distortion):
    """The mirror epipolar geometry holds in undistorted pixels: with the rig's plumb_bob lens
    distortion the proposals are as good (positions are undistorted first)."""
    cap = capture(rig, artefacts=False, distortion=distortion)
    session = front_only(cap)
    lab, fits = propose_mirrors(cap.dots, session, label_dots(cap.dots, session))
    for v, view in enumerate(VIEWS[1:], 1):
        fit = fits[view]
        assert fit is not None, f"{rig} {view}: no epipole found"
        # the rig's mirrors are parallel to the camera's y axis: the epipole is at v = cy
        e = fit.epipole[:2] / fit.epipole[2]
        assert abs(e[1] - cap.session.camera.K[1, 2]) < 3.0
        vis = cap.visible(v)
        proposed = np.flatnonzero(lab.proposed[v] & (lab.dot[v] >= 0))
        near = nearest_truth(cap, v, lab.uv[v, proposed])
        err = np.linalg.norm(lab.uv[v, proposed] - cap.truth.uv[v, proposed], axis=1)
        right = (near == proposed) & vis[proposed] & (err < CLEAN_TOL_PX)
        recovered = right.sum() / vis.sum()
        wrong = np.sum(~right) / max(len(proposed), 1)
        print(f"{rig} {view}: recovered {recovered:.2f} of {vis.sum()} visible, "
              f"{np.sum(~right)} wrong of {len(proposed)} proposals")
        assert recovered >= PROPOSAL_MIN_RECOVERED
        assert wrong <= PROPOSAL_MAX_WRONG_SHARE
        assert np.all((lab.confidence[v, proposed] >= 0) & (lab.confidence[v, proposed] <= 1))
        # the model predicts where a marker's mirror image is (the page shows where to look)
        both = np.flatnonzero(vis & np.isfinite(lab.uv[0, :, 0]))
        miss = np.linalg.norm(fit.predict(session, lab.uv[0, both]) - cap.truth.uv[v, both],
                              axis=1)
        print(f"{rig} {view}: predicted mirror position error median {np.median(miss):.2f} "
              f"p90 {np.percentile(miss, 90):.2f} px; support {fit.support:.2f}")
        assert np.median(miss) < 2.0 and 0.3 < fit.support <= 1.0


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("artefacts", [False, True], ids=["clean", "artefacts"])
def test_no_proposal_for_markers_the_mirror_does_not_see(rig, artefacts):
    """A complete session (every visible marker placed): the markers left without a mirror
    position are the ones the mirror does not see, and none gets a proposal (leftover dots are
    fragments, or lie near a click that accounts for them)."""
    cap = capture(rig, artefacts)
    lab, _ = propose_mirrors(cap.dots, cap.session, label_dots(cap.dots, cap.session))
    assert not np.any(lab.proposed & (lab.dot >= 0))


#: The set-up page's "accept" threshold (label/setup_app.py ACCEPT_CONFIDENCE, as facecap detect's
#: default --min-confidence): a proposal above it is pre-selected for the user.
ACCEPT_CONFIDENCE = 0.6


def test_no_confident_proposal_onto_another_markers_dot():
    """The set-up page's case (tests/test_label_browser.py: triple24, seed 0, frame 0, every
    artefact on, only the front view clicked): forehead_04 faces mirror_right exactly edge-on
    (90 deg, hidden); its epipolar line passes over forehead_07's blue dot, which JPEG splits
    into a blue and a magenta blob 1.2 px apart, and the magenta one (forehead_04's colour)
    was proposed for it 39.5 px off its true position with confidence 0.97. One physical dot
    is one marker's: forehead_07 keeps it, forehead_04 gets no confident proposal, and no
    proposal above the accept threshold is a dot more than 3 px off its marker."""
    cap = capture("triple24", artefacts=True)
    session = front_only(cap)
    pos = np.full((len(VIEWS), len(session.markers), 2), np.nan)
    seen = cap.truth.visible[0]
    pos[0, seen] = cap.session.initial_positions()[0, seen]
    lab, _ = propose_mirrors(cap.dots, session, label_dots(cap.dots, session, pos))
    v = VIEWS.index("mirror_right")
    names = list(session.marker_names)
    i, owner = names.index("forehead_04"), names.index("forehead_07")
    assert not cap.truth.visible[v, i] and cap.truth.visible[v, owner]
    assert not (lab.dot[v, i] >= 0 and lab.confidence[v, i] >= ACCEPT_CONFIDENCE), \
        f"forehead_04 proposed {np.linalg.norm(lab.uv[v, i] - cap.truth.uv[v, i]):.1f} px " \
        f"off with confidence {lab.confidence[v, i]:.2f}"
    assert np.linalg.norm(lab.uv[v, owner] - cap.truth.uv[v, owner]) < ARTEFACT_TOL_PX
    for w in (1, 2):
        made = np.flatnonzero(lab.proposed[w] & (lab.dot[w] >= 0)
                              & (lab.confidence[w] >= ACCEPT_CONFIDENCE))
        err = np.linalg.norm(lab.uv[w, made] - cap.truth.uv[w, made], axis=1)
        assert np.all(err <= 3.0), [(names[k], round(float(e), 1))
                                    for k, e in zip(made, err) if e > 3.0]
        # one physical dot, one marker: no two proposals within a fragment's distance
        uv = lab.uv[w][lab.dot[w] >= 0]
        d = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
        assert d.min() > 1.5


def test_k_model_leave_one_out_and_extrapolation():
    """A synthetic mirror (epipole far to the side, k smooth over the face, 0.3 px noise): the
    leave-one-out k of each pair agrees with a refit without that pair (median 0.06 px, max
    0.46 px measured: the refit also moves the epipole); a pair put 15 px along its line at the
    cloud's edge pulls its in-sample prediction ~12 px but not its leave-one-out one; and the
    along-line sigma where the cubic extrapolates is several times the fit's own."""
    rng = np.random.default_rng(5)
    n = 30
    p = rng.uniform([250, 100], [470, 380], size=(n, 2))
    e = np.array([-1400.0, 239.5, 1.0])
    k_true = 0.85 + 0.05 * (p[:, 0] - 360) / 200 + 0.02 * ((p[:, 1] - 240) / 200) ** 2
    m = e[:2] + k_true[:, None] * (p - e[:2]) + rng.normal(0, 0.3, size=(n, 2))
    _, km = _fit_k(p, m)
    _, k, r = _line_geometry(e, p, m)
    k_loo, sigma = _k_predict(km, p, r, np.arange(n))
    refit = np.empty(n)
    for i in range(n):
        keep = np.arange(n) != i
        _, kmi = _fit_k(p[keep], m[keep])
        refit[i] = (_k_design(p[i:i + 1], kmi.centre, kmi.scale) @ kmi.coef)[0]
    diff = np.abs(refit - k_loo) * r
    assert np.median(diff) < 0.15 and diff.max() < 1.0, diff
    # a wrong pair at the edge
    i = int(np.argmax(p[:, 0]))
    wrong = m.copy()
    wrong[i] += 15.0 * (p[i] - e[:2]) / np.linalg.norm(p[i] - e[:2])
    _, kmw = _fit_k(p, wrong)
    _, kw, rw = _line_geometry(e, p, wrong)
    k_loo_w, sigma_w = _k_predict(kmw, p, rw, np.arange(n))
    in_sample = (_k_design(p, kmw.centre, kmw.scale) @ kmw.coef)[i]
    assert abs(in_sample - k_true[i]) * rw[i] > 8.0             # the pull the old fit had
    assert abs(k_loo_w[i] - k_true[i]) * rw[i] < 1.5
    assert abs(kw[i] - k_loo_w[i]) * rw[i] > 1.8 * sigma_w[i]  # stands out (2.2 measured)
    # extrapolation: a point far outside the pairs' front positions vs one in their middle
    pa = np.vstack([p, [[150.0, 240.0], [360.0, 240.0]]])
    _, _, ra = _line_geometry(e, pa, pa)
    _, sa = _k_predict(km, pa, ra, np.arange(n))
    assert sa[n] > 4.0 * km.sigma and sa[n + 1] < 1.5 * km.sigma


def test_proposal_keeps_given_mirror_positions():
    """In the default mode a marker already placed in a mirror keeps its snapped dot; 'replace'
    re-proposes it and agrees with the snap."""
    cap = capture(RIGS[0], artefacts=False)
    snapped = label_dots(cap.dots, cap.session)
    kept, _ = propose_mirrors(cap.dots, cap.session, snapped)
    placed = np.isfinite(snapped.given[1:, :, 0])
    np.testing.assert_array_equal(kept.dot[1:][placed], snapped.dot[1:][placed])
    redo, _ = propose_mirrors(cap.dots, cap.session, snapped, replace_given=True)
    both = placed & (redo.dot[1:] >= 0)
    assert both.sum() >= 0.9 * placed.sum()
    assert np.mean(redo.dot[1:][both] == snapped.dot[1:][both]) >= 0.97
    init = labelled_initial(cap.session, redo, min_confidence=1.1)   # no proposal written
    assert all(init[i].keys() == cap.session.markers[i].initial.keys()
               for i in range(len(init)))


# ------------------------------------------------------------------------------------ verb
@pytest.fixture(scope="module")
def rig_folder(tmp_path_factory):
    """An image folder with frame 0 (PNG) and its session.yaml."""
    import cv2

    cap = capture(RIGS[0], artefacts=False)
    root = tmp_path_factory.mktemp("detect")
    frames = root / "frames"
    frames.mkdir()
    assert cv2.imwrite(str(frames / "frame_000000.png"), cap.image)
    (root / "session.yaml").write_text(session_text(
        session_dict(cap.sim, cap.truth, None, source_uri="frames")))
    return root, cap


def test_verb_writes_a_valid_session_and_refuses_to_overwrite(rig_folder, capsys):
    root, cap = rig_folder
    out = root / "new.yaml"
    args = ["detect", str(root / "frames"), "--session", str(root / "session.yaml"),
            "--out", str(out)]
    assert facecap(args) == 0
    printed = capsys.readouterr().out
    assert "front: " in printed and "largest correction" in printed and str(out) in printed
    s = load_session(out)
    init = s.initial_positions()
    for v in range(len(VIEWS)):
        vis = cap.visible(v) & np.isfinite(init[v, :, 0]) \
            & (cap.truth.view_angle[v] <= EDGE_ON_DEG)
        err = np.linalg.norm(init[v][vis] - cap.truth.uv[v][vis], axis=1)
        assert np.all(err < CLEAN_TOL_PX)
    assert s.source.uri == str(root / "frames")
    assert yaml.safe_load(out.read_text())["source"]["uri"] == "frames"   # relative to out
    before = out.read_text()
    assert facecap(args) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert out.read_text() == before
    assert facecap(args + ["--force", "--propose", "all"]) == 0
    assert "proposed" in capsys.readouterr().out
    load_session(out)


@pytest.mark.parametrize("extra, needle", [
    (["--frame", "3"], "past the end"),
    (["--min-confidence", "2"], "--min-confidence"),
])
def test_verb_errors_are_one_line(rig_folder, tmp_path, capsys, extra, needle):
    root, _ = rig_folder
    rc = facecap(["detect", str(root / "frames"), "--session", str(root / "session.yaml"),
                  "--out", str(tmp_path / "x.yaml"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.yaml").exists()


def test_verb_on_the_sample_bag(tmp_path, capsys):
    """An .mcap bag is a source too (bags/sample.mcap with its session, frames JPEG-compressed
    twice): the written session loads and the snapped front positions stay near the clicks."""
    bag = REPO / "bags" / "sample.mcap"
    session = REPO / "bags" / "sample.session.yaml"
    out = tmp_path / "sample.detected.yaml"
    assert facecap(["detect", str(bag), "--session", str(session), "--out", str(out),
                    "--propose", "off"]) == 0
    assert "mirror_right:" in capsys.readouterr().out
    given, written = load_session(session), load_session(out)
    a, b = given.initial_positions(), written.initial_positions()
    np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b))   # nothing lost or invented
    moved = np.linalg.norm(a - b, axis=2)[np.isfinite(a[..., 0])]
    assert np.max(moved) <= LABEL_GATE_PX and np.median(moved) < 1.5


def test_verb_bad_inputs(rig_folder, tmp_path, capsys):
    root, _ = rig_folder
    bad = tmp_path / "bad.yaml"
    bad.write_text("facecap_session: 1\nmarkers: []\n")
    for args in (["detect", str(root / "frames"), "--session", str(bad)],
                 ["detect", str(tmp_path / "missing.mkv"), "--session",
                  str(root / "session.yaml"), "--out", str(tmp_path / "y.yaml")]):
        assert facecap(args) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
