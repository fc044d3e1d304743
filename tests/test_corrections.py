"""Corrections of a tracked take (issue 11, part 2): the file format and its one-line refusals,
and ``facecap process --corrections`` re-placing a marker from its frame on, checked against the
synthetic rig's ground truth."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from facecap_bringup.cli import main as facecap
from facecap_common.csvfiles import read_markers_2d
from facecap_common.session import load_session
from facecap_common.stages import MarkerStatus
from facecap_tracker.corrections import (CorrectionsError, CorrectionSchedule, Corrections,
                                         corrections_text, load_corrections, parse_corrections,
                                         session_with_first_frame)

FRAMES = 8
#: The corrected frame (the marker is wrong before it, right from it on).
FIXED_AT = 3
#: How far (px) the bad seed lies from its dot: beyond tracker.snap_px (4), so it finds no dot.
SEED_ERROR_PX = 9.0
#: The correction's click error (px): within snap_px, the tracker snaps it to the dot.
CLICK_ERROR_PX = (1.5, -1.0)
#: A measured, snapped track lies this close to the truth (the rig's snapping: ~0.2 px).
SNAP_TOLERANCE_PX = 0.8


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    sim = tmp_path_factory.mktemp("rig")
    assert facecap(["sim", "--out", str(sim), "--frames", str(FRAMES), "--seed", "3"]) == 0
    return sim, load_session(sim / "session.yaml"), np.load(sim / "ground_truth.npz")


def _isolated_front_marker(session, truth) -> tuple[int, np.ndarray]:
    """A front-view marker visible in every frame, and a unit direction from its dot that leads
    away from its nearest neighbour (so a seed there finds no dot)."""
    uv, vis = truth["uv"][:, 0], truth["visible"][:, 0]              # (F, N, 2), (F, N)
    placed = np.isfinite(session.initial_positions()[0, :, 0])
    best, best_gap = -1, 0.0
    for i in np.flatnonzero(vis.all(axis=0) & placed):
        d = np.linalg.norm(uv[0] - uv[0, i], axis=1)
        d[i] = np.inf
        if d.min() > best_gap:
            best, best_gap = i, d.min()
    d = np.linalg.norm(uv[0] - uv[0, best], axis=1)
    d[best] = np.inf
    away = uv[0, best] - uv[0, int(np.argmin(d))]
    return int(best), away / np.linalg.norm(away)


def _process(tmp_path, sim, session_path, *extra):
    out = tmp_path / "out"
    assert facecap(["process", str(sim / "capture.mkv"), "--session", str(session_path),
                    "--out", str(out), "--quiet", "--no-rrd", "--no-bag", "--force",
                    *extra]) == 0
    return out


@pytest.fixture(scope="module")
def bad_seed(rig, tmp_path_factory):
    """A session whose first-frame click of one front marker lies SEED_ERROR_PX off its dot,
    and the tracks of an uncorrected run over it."""
    sim, session, truth = rig
    marker, away = _isolated_front_marker(session, truth)
    data = yaml.safe_load((sim / "session.yaml").read_text())
    data["camera"]["camera_info"] = str(sim / "camera_info.yaml")
    seed = truth["uv"][0, 0, marker] + SEED_ERROR_PX * away
    data["markers"][marker]["initial"]["front"] = [round(float(c), 2) for c in seed]
    # without the line search (tracker step 9), which finds this dot on its mirror image's
    # epipolar line: the track must stay wrong for a correction to have something to fix
    data["tracker"] = {**(data.get("tracker") or {}), "line_search_px": 0.0}
    tmp = tmp_path_factory.mktemp("bad_seed")
    path = tmp / "session.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    out = _process(tmp, sim, path)
    frames = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    return path, marker, frames


def _front_error(frames, truth, marker) -> np.ndarray:
    """(F,) distance of the marker's front track to the truth (NaN where not tracked)."""
    uv = np.array([m.uv[0, marker] for m in frames])
    return np.linalg.norm(uv - truth["uv"][:, 0, marker], axis=1)


def test_a_correction_moves_the_track_to_the_truth_from_its_frame_on(rig, bad_seed, tmp_path):
    sim, session, truth = rig
    path, marker, before = bad_seed
    name = session.marker_names[marker]
    e_before = _front_error(before, truth, marker)
    # the bad seed found no dot: the track is far from the truth (or lost) at the fixed frame
    assert not (e_before[FIXED_AT] < 3.0)
    click = truth["uv"][FIXED_AT, 0, marker] + np.array(CLICK_ERROR_PX)
    fixes = tmp_path / "corrections.yaml"
    fixes.write_text(yaml.safe_dump({"facecap_corrections": 1, "corrections": [
        {"frame": FIXED_AT, "marker": name, "view": "front",
         "uv": [float(c) for c in click]}]}))
    out = _process(tmp_path, sim, path, "--corrections", str(fixes))
    after = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    e_after = _front_error(after, truth, marker)
    # before the corrected frame nothing changed; from it on the track is on the dot
    np.testing.assert_allclose(e_after[:FIXED_AT], e_before[:FIXED_AT], atol=1e-3)
    assert np.all(e_after[FIXED_AT:] < SNAP_TOLERANCE_PX), e_after
    assert after[FIXED_AT].status[0, marker] == MarkerStatus.MEASURED
    report = json.loads((out / "report.json").read_text())
    assert report["corrections"] == {"file": str(fixes.resolve()), "entries": 1, "applied": 1}


def test_a_frame_0_correction_replaces_the_first_click(rig, bad_seed, tmp_path):
    sim, session, truth = rig
    path, marker, _ = bad_seed
    fixes = tmp_path / "corrections.yaml"
    fixes.write_text(yaml.safe_dump({"facecap_corrections": 1, "corrections": [
        {"frame": 0, "marker": session.marker_names[marker], "view": "front",
         "uv": [float(c) for c in truth["uv"][0, 0, marker]]}]}))
    out = _process(tmp_path, sim, path, "--corrections", str(fixes))
    after = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    assert np.all(_front_error(after, truth, marker) < SNAP_TOLERANCE_PX)


def test_occluded_marks_the_marker_lost_from_its_frame_on(rig, tmp_path):
    sim, session, truth = rig
    marker, _ = _isolated_front_marker(session, truth)
    corr = parse_corrections({"facecap_corrections": 1, "corrections": [
        {"frame": FIXED_AT, "marker": session.marker_names[marker], "view": "mirror_left"
         if np.isfinite(session.initial_positions()[1, marker, 0]) else "front",
         "occluded": True}]}, session)
    fixes = tmp_path / "corrections.yaml"
    fixes.write_text(corrections_text(corr, session))
    assert len(load_corrections(fixes, session)) == 1          # the written text reads back
    out = _process(tmp_path, sim, sim / "session.yaml", "--corrections", str(fixes))
    frames = read_markers_2d(out / "markers_2d.csv", session.marker_names)
    v = int(corr.view[0])
    assert frames[FIXED_AT - 1].status[v, marker] != MarkerStatus.LOST
    assert all(m.status[v, marker] == MarkerStatus.LOST for m in frames[FIXED_AT:])
    placed = np.isfinite(session.initial_positions()[v, :, 0])
    placed[marker] = False
    assert frames[-1].tracked[v, placed].sum() >= 0.8 * placed.sum()    # the others still run


def test_schedule_groups_by_frame_and_frame_0_goes_to_the_session(rig):
    _, session, _ = rig
    names = session.marker_names
    corr = parse_corrections({"facecap_corrections": 1, "corrections": [
        {"frame": 5, "marker": names[2], "view": "front", "uv": [300, 200]},
        {"frame": 0, "marker": names[1], "view": "mirror_left", "occluded": True},
        {"frame": 5, "marker": names[0], "view": "front", "uv": [310, 210]},
        {"frame": 0, "marker": names[0], "view": "front", "uv": [301.5, 202.25]},
    ]}, session)
    assert corr.frame.tolist() == [0, 0, 5, 5]                 # sorted by frame, view, marker

    class Recorder:
        def __init__(self):
            self.calls = []

        def reinitialise(self, m, v, uv):
            self.calls.append((m, v, tuple(uv)))

    rec = Recorder()
    sched = CorrectionSchedule(corr)
    assert [sched.apply(rec, f) for f in range(7)] == [0, 0, 0, 0, 0, 2, 0]
    assert rec.calls == [(0, 0, (310.0, 210.0)), (2, 0, (300.0, 200.0))]
    s0 = session_with_first_frame(session, corr)
    p = s0.initial_positions()
    assert tuple(p[0, 0]) == (301.5, 202.25)
    assert np.isnan(p[1, 1]).all()
    assert session_with_first_frame(session, Corrections.empty()) is session


GOOD = {"frame": 2, "marker": None, "view": "front", "uv": [300.0, 200.0]}


@pytest.mark.parametrize("change,match", [
    ({"marker": "no_such_marker"}, "corrections[0].marker: 'no_such_marker' is not a marker"),
    ({"view": "mirror_top"}, "corrections[0].view: 'mirror_top' is not one of front"),
    ({"frame": FRAMES}, f"corrections[0].frame: {FRAMES} is beyond the take"),
    ({"frame": -1}, "corrections[0].frame: expected a frame number >= 0"),
    ({"frame": "3"}, "corrections[0].frame: expected a frame number"),
    ({"uv": [300.0]}, "corrections[0].uv: expected [x, y] pixels"),
    ({"uv": [300.0, float("nan")]}, "corrections[0].uv: expected [x, y] pixels"),
    ({"uv": [-5.0, 200.0]}, "corrections[0].uv: [-5.0, 200.0] is outside the 720x480 image"),
    ({"occluded": True}, "corrections[0]: give either uv: [x, y] or occluded: true"),
    ({"colour": "red"}, "corrections[0]: 'colour': unknown key"),
])
def test_malformed_corrections_are_refused_with_one_line(rig, tmp_path, capsys, change, match):
    sim, session, _ = rig
    entry = {**GOOD, "marker": session.marker_names[0], **change}
    fixes = tmp_path / "corrections.yaml"
    fixes.write_text(yaml.safe_dump({"facecap_corrections": 1, "corrections": [entry]}))
    out = tmp_path / "out"
    assert facecap(["process", str(sim / "capture.mkv"), "--session", str(sim / "session.yaml"),
                    "--out", str(out), "--quiet", "--no-rrd", "--no-bag",
                    "--corrections", str(fixes)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(fixes) in err and match in err, err
    assert not (out / "markers_2d.csv").exists()


@pytest.mark.parametrize("text,match", [
    ("corrections: []\n", "facecap_corrections: expected 1"),
    ("facecap_corrections: 1\ncorrections: {frame: 1}\n", "corrections: expected a list"),
    ("facecap_corrections: 1\ncorrections: [[1, 2]]\n", "corrections[0]: expected a mapping"),
    ("facecap_corrections: 1\ncorrections: [\n", "not valid YAML"),
    ("facecap_corrections: 1\nfixes: []\n", "'fixes': unknown key"),
])
def test_malformed_files_are_refused_with_one_line(rig, tmp_path, text, match):
    _, session, _ = rig
    fixes = tmp_path / "c.yaml"
    fixes.write_text(text)
    with pytest.raises(CorrectionsError) as e:
        load_corrections(fixes, session)
    assert "\n" not in str(e.value) and str(fixes) in str(e.value) and match in str(e.value)


def test_twice_the_same_marker_view_and_frame_is_refused(rig):
    _, session, _ = rig
    e = {"frame": 1, "marker": session.marker_names[0], "view": "front", "uv": [300, 200]}
    with pytest.raises(CorrectionsError, match=r"corrections\[1\]: .* corrected twice"):
        parse_corrections({"facecap_corrections": 1, "corrections": [e, dict(e)]}, session)
