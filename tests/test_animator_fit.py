"""Model fitting (paper 5.1): the generic model onto a subject's neutral markers and onto a
scanned head; the `facecap fit-model` verb."""
import json
import subprocess

import numpy as np
import pytest

from conftest import REPO, console_script
from facecap_animator.attach import attach_markers
from facecap_animator.face_model import generic_model, load_model, save_model
from facecap_animator.fit import FitError, fit_to_markers, fit_to_scan
from facecap_common.csvfiles import Points3DWriter
from facecap_common.session import load_session
from facecap_sim.head import generic_head

SESSION = REPO / "bags" / "sample.session.yaml"
# a subject with a wider, shorter, deeper face than the rig's head
SUBJECT_SCALE = np.array([1.08, 0.95, 1.03])


@pytest.fixture(scope="module")
def model():
    return generic_model()


def _subject():
    session = load_session(SESSION)
    head = generic_head()
    neutral = np.full((len(session.markers), 3), np.nan)
    for i, n in enumerate(session.marker_names):
        if n in head.names:
            neutral[i] = head.neutral[head.names.index(n)] / 1000 * SUBJECT_SCALE
    return session, neutral


def test_fit_to_markers_puts_the_skin_through_the_markers(model):
    session, neutral = _subject()
    regions = [m.region for m in session.markers]
    fitted, att, report = fit_to_markers(model, neutral, regions, session.marker_names)
    assert report["distance_after_mm"] < 0.5 < report["distance_before_mm"]
    # the markers lie on the fitted skin, in the subject's own head frame (no similarity left)
    assert abs(att.similarity.scale - 1) < 0.005
    assert np.nanmax(att.distance_m) < 5e-4
    # the avatar has the subject's size
    size = lambda V: np.ptp(V[model.mobility > 0.9], axis=0)
    ratio = size(fitted.vertices) / size(model.vertices)
    assert np.mean(ratio) == pytest.approx(np.mean(SUBJECT_SCALE), rel=0.03)
    assert fitted.n_vertices == model.n_vertices and fitted.name == "fitted"


def test_fit_to_markers_with_correspondences_takes_the_proportions(model):
    """With an attachment saying where each marker is on the model (here: where the rig's
    markers are on it, the rig's head being the model's), the subject's proportions follow."""
    session, neutral = _subject()
    regions = [m.region for m in session.markers]
    designed = attach_markers(model, neutral / SUBJECT_SCALE, regions, session.marker_names)
    fitted, att, report = fit_to_markers(model, neutral, regions, session.marker_names,
                                         attachment=designed)
    np.testing.assert_allclose(designed.points_m(fitted)[designed.attached],
                               neutral[designed.attached], atol=1e-3)
    width = lambda m: np.linalg.norm(m.landmark("mouth_corner_left")
                                     - m.landmark("mouth_corner_right"))
    height = lambda m: np.linalg.norm(m.landmark("brow_left") - m.landmark("chin"))
    assert width(fitted) / width(model) == pytest.approx(SUBJECT_SCALE[0], rel=0.04)
    assert height(fitted) / height(model) == pytest.approx(SUBJECT_SCALE[1], rel=0.03)


def test_fit_to_scan_from_landmarks(model):
    """A 'scan' = the model under a smooth non-rigid warp, in millimetres and in the scanner's own
    pose; fitted from 14 landmarks (plus surface snapping) it matches the warped model."""
    rng = np.random.default_rng(0)
    warp = lambda v: v * [1.06, 0.97, 1.0] + 0.004 * np.sin(v * 25)
    a = 0.4
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t = np.array([0.3, -0.1, 1.2])
    to_scan = lambda v: (v @ R.T + t) * 1000.0                      # metres -> scanner mm
    truth = warp(model.vertices)
    scan = to_scan(truth)
    names = ["nose_tip", "chin", "mouth_corner_left", "mouth_corner_right", "eye_inner_left",
             "eye_outer_left", "eye_inner_right", "eye_outer_right", "forehead_centre",
             "brow_left", "brow_right", "ear_left", "ear_right", "crown"]
    lm = {n: scan[model.landmarks[n]].tolist() for n in names}
    fitted, report = fit_to_scan(model, scan[rng.permutation(len(scan))], lm, scan_scale=1e-3,
                                 surface_samples=400)
    assert report["residual_after_mm"] < 0.01 < report["residual_before_mm"]
    # compare in the model frame: the rigid transform undone
    from facecap_animator.attach import umeyama
    lms = np.array([truth[model.landmarks[n]] for n in names])
    fit_l = np.array([fitted.landmark(n) for n in names])
    align = umeyama(lms, fit_l, with_scale=False)
    err = np.linalg.norm(fitted.vertices - align.apply(truth), axis=1)
    face = (model.mobility > 0.9)
    assert np.median(err[face]) < 1.5e-3 and np.percentile(err[face], 95) < 4e-3
    with pytest.raises(FitError, match="not a landmark"):
        fit_to_scan(model, scan, {"nose": [0, 0, 0], **lm})
    with pytest.raises(FitError, match="at least"):
        fit_to_scan(model, scan, {n: lm[n] for n in names[:3]})


def test_fit_model_verb(tmp_path):
    session, neutral = _subject()
    csv = tmp_path / "facial_motion.csv"
    with Points3DWriter(csv, session.marker_names) as w:
        w.write(0, 1_767_225_600_000_000_000, neutral)
    out = tmp_path / "subject.obj"
    cmd = [str(console_script("facecap")), "fit-model", "--markers", str(csv), "--session",
           str(SESSION), "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    fitted = load_model(out)
    assert fitted.n_vertices == generic_model().n_vertices
    att = json.loads((tmp_path / "subject.attachment.json").read_text())
    assert len(att["markers"]) == len(session.markers)
    # an existing output is refused without --force, with one line
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "exists" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = subprocess.run(cmd + ["--force"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    # a scan: the generic model saved as OBJ, with landmarks in its own metres
    scan = tmp_path / "scan.obj"
    save_model(generic_model(), scan)
    lmk = tmp_path / "lm.json"
    g = generic_model()
    lmk.write_text(json.dumps({n: g.landmark(n).tolist() for n in
                               ("nose_tip", "chin", "mouth_corner_left", "mouth_corner_right",
                                "eye_outer_left", "eye_outer_right")}))
    r = subprocess.run([str(console_script("facecap")), "fit-model", "--scan", str(scan),
                        "--landmarks", str(lmk), "--scan-units", "m", "--out",
                        str(tmp_path / "scanfit.obj")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(load_model(tmp_path / "scanfit.obj").vertices, g.vertices,
                               atol=1e-5)
