"""The synthetic rig's headband option (``RigConfig.headband``): rigid dots high on the forehead
and temples that the session lists as rigid markers (docs/sim-rigs.md).

Tolerances:
    RIGID_MM      a headband dot's head-frame position over the take vs frame 0     1e-9 mm
    CENTROID_PX   rendered dot centroid vs projected truth (selftest's bound)        0.5 px
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from facecap_sim.capture import Simulator, session_dict
from facecap_sim.config import RIG_PRESETS, SimConfig
from facecap_sim.head import HEADBAND_AZIMUTH_DEG
from facecap_sim.selftest import CENTROID_TOLERANCE_PX, check_centroids

RIGID_MM = 1e-9
FRAMES = (0, 20, 45)


def _cfg(rig: str, headband: bool = True) -> SimConfig:
    cfg = SimConfig(frames=60, rig=replace(RIG_PRESETS[rig], headband=headband))
    return replace(cfg, artefacts=cfg.artefacts.clean())


@pytest.fixture(scope="module", params=sorted(RIG_PRESETS))
def band(request):
    sim = Simulator(_cfg(request.param))
    return sim, [sim.truth(f) for f in FRAMES]


def _band_index(rig):
    return np.array([i for i, n in enumerate(rig.marker_names) if n.startswith("headband_")])


def test_headband_dots_exist_after_the_ear_markers_and_are_rigid(band):
    sim, truths = band
    rig, head = sim.rig, sim.rig.head
    idx = _band_index(rig)
    assert len(idx) == len(HEADBAND_AZIMUTH_DEG) == 6
    assert rig.n_markers == 57 + 6 and head.n == 60
    assert list(rig.marker_names[:54]) == list(Simulator(_cfg(rig.cfg.name, False)).rig
                                               .marker_names[:54])  # the others keep their index
    assert all(rig.marker_regions[i] == "ear" for i in idx) and head.rigid[idx].all()
    for tr in truths:        # moves with the skull only: R^-1 (X - t) is its neutral position
        assert np.abs((tr.X[idx] - tr.t) @ tr.R - head.neutral[idx]).max() < RIGID_MM
        assert np.all(tr.displacement[idx] == 0)
    # high above the ear line (head frame y down): 60-100 mm above the ear markers
    ears = np.array([g == "ear" for g in head.groups])
    above = head.neutral[ears, 1].mean() - head.neutral[idx, 1]
    assert np.all((above > 60) & (above < 100)), above
    # the head frame origin is the centroid of all rigid dots; the skull has not moved
    tr0 = truths[0]
    X0 = tr0.X[:head.n]
    np.testing.assert_allclose(X0[head.rigid].mean(0), tr0.t, atol=1e-9)
    np.testing.assert_allclose(X0[ears].mean(0), rig.cfg.head_origin_mm, atol=1e-9)


def test_headband_dots_are_seen_in_front_and_a_mirror_and_render_where_the_truth_is(band):
    sim, truths = band
    idx = _band_index(sim.rig)
    vis0 = truths[0].visible[:, idx]
    assert vis0[0].all(), "every headband dot in the front view at the neutral frame"
    assert (vis0[1] | vis0[2]).all(), "and in a mirror: each has a 3D point"
    for tr in truths:        # triangulable (two views) in most frames as the head turns
        assert (tr.visible[:, idx].sum(0) >= 2).sum() >= 5
    rep = check_centroids(sim.cfg, 0)
    mine = np.isin(rep.marker, idx)
    assert mine.sum() >= 10 and np.all(rep.error_px[mine] < CENTROID_TOLERANCE_PX)


def test_session_lists_the_headband_as_rigid_and_the_default_rig_has_none(band):
    sim, truths = band
    rigid = session_dict(sim, truths[0], None)["head"]["rigid_markers"]
    assert rigid == ["ear_l_upper", "ear_l_lower", "ear_r_upper", "ear_r_lower"] + [
        f"headband_{i:02d}" for i in range(6)]
    plain = Simulator(_cfg(sim.rig.cfg.name, headband=False))
    assert plain.rig.n_markers == 57 and not _band_index(plain.rig).size
    assert session_dict(plain, plain.truth(0), None)["head"]["rigid_markers"] == rigid[:4]
    np.testing.assert_array_equal(plain.rig.head_origin, plain.rig.cfg.head_origin_mm)
