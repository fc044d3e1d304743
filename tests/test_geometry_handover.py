"""The reconstructor's hand-over folder (facecap_geometry.handover) and head_frame.yaml
(facecap_geometry.head_frame_file): what a restarted reconstructor takes over, and the refusal of
a file that does not fit."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from facecap_geometry.handover import HEAD_FRAME, MIRRORS, Handover
from facecap_geometry.head_frame_file import (HeadFrameFileError, load_head_frame,
                                              save_head_frame)
from facecap_geometry.reconstructor import Reconstructor

from geometry_support import markers_2d, session_for, simulator


@pytest.fixture(scope="module")
def run():
    """A progressive reconstructor (as the node's) over 16 frames of the default rig."""
    sim = simulator()
    session = session_for(sim, plane_frames=12, first_plane_frames=6)
    rec = Reconstructor(session, progressive=True)
    for m in markers_2d(sim, range(16), sigma_px=0.3, seed=2):
        rec.update(m)
    return sim, session, rec


def test_the_folder_hands_the_planes_and_the_head_frame_to_the_next_reconstructor(run, tmp_path):
    sim, session, rec = run
    handover = Handover(tmp_path / "state", session, period_s=1.0)
    config, taken = handover.resume(session.reconstruction)
    assert taken == [] and config == session.reconstruction      # an empty folder: afresh
    handover.save(rec, now=0.0)
    assert (tmp_path / "state" / MIRRORS).exists() and (tmp_path / "state" / HEAD_FRAME).exists()
    config, taken = Handover(tmp_path / "state", session).resume(session.reconstruction)
    assert taken == ["the mirror planes", "the head frame"]
    nxt = Reconstructor(session, config=config, progressive=True, resume_pose=True)
    assert nxt.report.method == "file" and nxt.head.referenced and not nxt.calibrating
    assert np.allclose(nxt.head.neutral, rec.head.neutral, equal_nan=True, atol=1e-9)
    assert np.allclose(nxt.head.origin, rec.head.origin, atol=1e-9)
    R, t = rec.head.last
    assert np.allclose(nxt.head.last[0], R, atol=1e-9) and np.allclose(nxt.head.last[1], t,
                                                                       atol=1e-9)
    # the same file for another take: its head frame, but the pose starts at the neutral one
    other = Reconstructor(session, config=config, progressive=True)
    assert other.head.last is None and np.allclose(other.head.neutral, rec.head.neutral,
                                                   equal_nan=True)
    assert [m.view for m in nxt.mirrors] == [m.view for m in rec.mirrors]
    assert all(np.allclose(a.u, b.u, atol=1e-8) and np.isclose(a.d_m, b.d_m, atol=1e-8)
               for a, b in zip(nxt.mirrors, rec.mirrors))
    # the head frame's last pose is written again only every period_s
    before = (tmp_path / "state" / HEAD_FRAME).stat().st_mtime_ns
    (tmp_path / "state" / HEAD_FRAME).write_text("# replaced\n")
    handover.save(rec, now=0.5)
    assert (tmp_path / "state" / HEAD_FRAME).read_text() == "# replaced\n"
    handover.save(rec, now=1.0)
    assert (tmp_path / "state" / HEAD_FRAME).stat().st_mtime_ns >= before
    assert yaml.safe_load((tmp_path / "state" / HEAD_FRAME).read_text())["facecap_head_frame"] == 1


def test_a_file_the_folder_cannot_give_is_skipped_and_named(run, tmp_path):
    sim, session, rec = run
    state = tmp_path / "state"
    Handover(state, session).save(rec)
    (state / HEAD_FRAME).write_text("facecap_head_frame: 1\norigin_mm: [1, 2]\n")
    config, taken = Handover(state, session).resume(session.reconstruction)
    assert taken[0] == "the mirror planes" and config.mirrors_file
    assert taken[1].startswith("not the head frame: ") and "origin_mm" in taken[1]
    assert not config.head_frame_file                # this take's own neutral frame instead


@pytest.mark.parametrize("edit, says", [
    (lambda d: d["rigid"].pop(next(iter(d["rigid"]))), "the session's rigid set is"),
    (lambda d: d["neutral_mm"].__setitem__("nobody", [0, 0, 0]), "another session"),
    (lambda d: d["last_pose"].__setitem__("q", [0, 0, 0, 2]), "unit quaternion"),
    (lambda d: d.__setitem__("facecap_head_frame", 7), "facecap_head_frame: expected 1"),
    (lambda d: d["rigid"][next(iter(d["rigid"]))].__setitem__("frames", -1), "whole number"),
], ids=["rigid set", "marker", "quaternion", "version", "frames"])
def test_a_head_frame_that_does_not_fit_the_session_is_refused_in_one_line(run, tmp_path, edit,
                                                                         says):
    sim, session, rec = run
    path = tmp_path / "head_frame.yaml"
    save_head_frame(path, rec.head.head_frame(), session)
    back = load_head_frame(path, session)                      # the file round-trips
    assert np.allclose(back.neutral, rec.head.neutral, equal_nan=True, atol=1e-9)
    assert back.frame_period_ns == sim.stamp_ns(1) - sim.stamp_ns(0)
    doc = yaml.safe_load(path.read_text())
    edit(doc)
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(HeadFrameFileError) as e:
        load_head_frame(path, session)
    assert says in str(e.value) and "\n" not in str(e.value) and str(path) in str(e.value)
