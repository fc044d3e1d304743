"""The generic face model (paper 5.1, fig. 7-8) and the marker attachment (5.2) on the rig."""
import json

import numpy as np
import pytest

from facecap_animator.attach import (Attachment, AttachmentError, attach_markers,
                                     closest_point_on_triangles, load_attachment)
from facecap_animator.face_model import (FACE_REGIONS, ModelError, generic_model, load_model,
                                         read_mesh, save_model)
from facecap_sim import config as sim_config
from facecap_sim.capture import Simulator

RIG_PRESETS = getattr(sim_config, "RIG_PRESETS", {"default": sim_config.SimConfig().rig})


@pytest.fixture(scope="module")
def model():
    return generic_model()


def test_model_size_regions_and_frame(model):
    assert 5000 <= model.n_vertices <= 10000
    assert model.triangles.max() < model.n_vertices
    # every one of the 11 regions has vertices
    counts = np.bincount(model.region, minlength=len(FACE_REGIONS))
    assert (counts > 20).all(), dict(zip(FACE_REGIONS, counts))
    # head frame: the face looks toward -z, x right, y down, metres, origin near the ears
    nose, chin = model.landmark("nose_tip"), model.landmark("chin")
    assert nose[2] < -0.09 and abs(nose[0]) < 1e-3
    assert chin[1] > nose[1] + 0.05
    assert model.landmark("mouth_corner_left")[0] > 0.02 > -0.02 > \
        model.landmark("mouth_corner_right")[0]
    ears = (model.landmark("ear_left") + model.landmark("ear_right")) / 2
    assert np.linalg.norm(ears) < 0.012
    # triangles face outward (away from the head's inside)
    V, T = model.vertices, model.triangles
    n = np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]])
    inside = np.array([0.0, 0.012, 0.003])
    skin = ~np.isin(T, model.eyeball_vertices).any(axis=1)
    assert (np.einsum("ij,ij->i", n[skin], V[T[skin]].mean(1) - inside) > 0).mean() > 0.97


def test_lips_are_separate(model):
    """The mouth slit: upper and lower lip vertices coincide at the neutral face but no triangle
    joins them between the corners, so the lower lip can move away."""
    up, lo = model.lip_upper, model.lip_lower
    assert len(up) == len(lo) >= 5
    assert up[0] == lo[0] and up[-1] == lo[-1]                     # shared corners
    inner_up, inner_lo = set(up[1:-1]), set(lo[1:-1])
    assert not inner_up & inner_lo
    np.testing.assert_allclose(model.vertices[up], model.vertices[lo], atol=1e-12)
    joined = [t for t in model.triangles if inner_up & set(t) and inner_lo & set(t)]
    assert joined == []
    assert (model.region[list(inner_up)] == FACE_REGIONS.index("upper_lip")).all()
    assert (model.region[list(inner_lo)] == FACE_REGIONS.index("lower_lip")).all()


def test_eyelids_close_over_the_eyeball(model):
    from facecap_animator.face_model import rotate_about_x
    for eye in model.eyes:
        lids = np.concatenate([eye.upper_lid, eye.lower_lid])
        r = np.linalg.norm(model.vertices[lids] - eye.centre_m, axis=1)
        assert (r > eye.radius_m).all()                            # outside the eyeball
        closed = rotate_about_x(model.vertices[lids], eye.centre_m, -model.lid_angle[lids])
        np.testing.assert_allclose(np.linalg.norm(closed - eye.centre_m, axis=1), r, atol=1e-9)
        # closed: the upper and lower lid margins meet (the slit's duplicate vertices)
        q_up = closed[: len(eye.upper_lid)] - eye.centre_m
        q_lo = closed[len(eye.upper_lid):] - eye.centre_m
        el_up = np.degrees(np.arctan2(-q_up[:, 1], -q_up[:, 2]))
        el_lo = np.degrees(np.arctan2(-q_lo[:, 1], -q_lo[:, 2]))
        assert el_up.min() > -1.5 and el_lo.max() < 1.5
        assert np.degrees(-model.lid_angle[eye.upper_lid]).max() > 15     # open by default


def test_save_and_load_round_trip(model, tmp_path):
    p = tmp_path / "head.obj"
    save_model(model, p)
    back = load_model(p)
    np.testing.assert_allclose(back.vertices, model.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.triangles, model.triangles)
    np.testing.assert_array_equal(back.region, model.region)
    assert back.landmarks == model.landmarks
    np.testing.assert_allclose(back.lid_angle, model.lid_angle, atol=1e-6)
    assert [e.side for e in back.eyes] == ["left", "right"]


def test_model_file_errors(tmp_path, model):
    with pytest.raises(ModelError, match="not found"):
        read_mesh(tmp_path / "nope.obj")
    p = tmp_path / "bare.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ModelError, match="no sidecar"):
        load_model(p)
    save_model(model, tmp_path / "m.obj")
    side = json.loads((tmp_path / "m.json").read_text())
    side["vertex_region"] = side["vertex_region"][:10]
    (tmp_path / "m.json").write_text(json.dumps(side))
    with pytest.raises(ModelError, match="vertex_region: expected"):
        load_model(tmp_path / "m.obj")


def test_ply_reader(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n")
    body = V.tobytes() + bytes([4]) + np.array([0, 1, 2, 3], "<i4").tobytes()
    (tmp_path / "q.ply").write_bytes(head + body)
    v, t = read_mesh(tmp_path / "q.ply")
    np.testing.assert_allclose(v, V)
    np.testing.assert_array_equal(t, [[0, 1, 2], [0, 2, 3]])
    ascii_ply = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                 "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                 "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    (tmp_path / "a.ply").write_text(ascii_ply)
    v, t = read_mesh(tmp_path / "a.ply")
    assert v.shape == (3, 3) and t.tolist() == [[0, 1, 2]]


def test_closest_point_on_triangles():
    rng = np.random.default_rng(1)
    A, B, C = (rng.normal(size=(200, 3)) for _ in range(3))
    P = rng.normal(size=(200, 3)) * 2
    q, b = closest_point_on_triangles(P, A, B, C)
    assert (b >= -1e-9).all() and np.allclose(b.sum(1), 1)
    # no point of a fine barycentric sampling is closer
    s = np.array([(i, j, 40 - i - j) for i in range(41) for j in range(41 - i)]) / 40.0
    grid = s[None, :, :1] * A[:, None] + s[None, :, 1:2] * B[:, None] + s[None, :, 2:] * C[:, None]
    best = np.linalg.norm(grid - P[:, None], axis=2).min(1)
    assert (np.linalg.norm(q - P, axis=1) <= best + 1e-9).all()


@pytest.mark.parametrize("preset", sorted(RIG_PRESETS))
def test_rig_markers_attach_to_their_regions(model, preset, tmp_path):
    """The rig's neutral markers (head frame, from frame 0's truth) land on the model: each on a
    triangle of its own region, within 3 mm of the skin, with a near-identity similarity."""
    sim = Simulator(sim_config.SimConfig(frames=1, rig=RIG_PRESETS[preset]))
    t0 = sim.truth(0)
    head = sim.rig.head
    X_head = (t0.X[: head.n] - t0.t) @ t0.R / 1000.0          # camera -> head frame, metres
    names = sim.rig.marker_names
    regions = sim.rig.marker_regions
    X = np.vstack([X_head, np.full((len(names) - head.n, 3), np.nan)])
    att = attach_markers(model, X, regions, names)
    face = np.isin(regions, FACE_REGIONS)
    assert (att.attached == face).all()
    assert np.nanmax(att.distance_m) < 3e-3
    assert abs(att.similarity.scale - 1) < 0.05
    tri_regions = model.region[model.triangles[att.triangle[face]]]
    own = np.array([FACE_REGIONS.index(r) for r in np.asarray(regions)[face]])
    assert (tri_regions == own[:, None]).any(axis=1).all()
    # sampling the model's vertices gives back the attachment points, near the markers
    pts = att.points_m(model)
    assert np.isnan(pts[~face]).all()
    err = np.linalg.norm(att.similarity.inverse_apply(pts[face]) - X[face], axis=1)
    assert err.max() < 3.5e-3
    S = att.sample_matrix(model.n_vertices)
    np.testing.assert_allclose(S[face] @ model.vertices, pts[face], atol=1e-12)
    # saved, edited (one marker pinned to a vertex), loaded
    path = att.save(tmp_path / "attachment.json")
    d = json.loads(path.read_text())
    k = int(np.flatnonzero(face)[0])
    pin = int(model.triangles[att.triangle[k], 0])
    d["markers"][k] = {"name": names[k], "region": regions[k], "vertex": pin}
    path.write_text(json.dumps(d))
    back = load_attachment(path, model)
    assert isinstance(back, Attachment)
    np.testing.assert_allclose(back.points_m(model)[k], model.vertices[pin])
    keep = face.copy()
    keep[k] = False
    np.testing.assert_allclose(back.points_m(model)[keep], pts[keep], atol=1e-8)


def test_attachment_refuses_too_few_markers(model):
    with pytest.raises(AttachmentError, match="at least 4"):
        attach_markers(model, np.zeros((2, 3)), ["nose", "nose"])
    with pytest.raises(AttachmentError, match="scale"):
        X = model.vertices[[model.landmarks[n] for n in ("nose_tip", "chin", "brow_left",
                                                         "brow_right", "cheek_left")]] * 1000
        attach_markers(model, X, ["nose", "jaw", "left_eye", "right_eye", "left_cheek"])


def test_the_generic_model_is_cached_on_disk_and_rebuilt_when_unreadable(tmp_path, monkeypatch):
    """generic_model() reads the model a previous process built (FACECAP_CACHE) and builds it
    again, equal, when the cached file is unreadable or the cache is off."""
    import dataclasses

    from facecap_animator import face_model as fm

    def fresh():
        fm._cached.cache_clear()
        return fm.generic_model()

    def same(a, b):
        for f in dataclasses.fields(fm.FaceModel):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(x, y, err_msg=f.name)

    monkeypatch.setenv(fm.CACHE_ENV, str(tmp_path))
    try:
        built = fresh()
        (path,) = tmp_path.glob("generic_model-*.pkl")
        same(fresh(), built)                                     # read back
        path.write_bytes(b"not a pickle")
        same(fresh(), built)                                     # rebuilt, rewritten
        assert path.read_bytes() != b"not a pickle"
        monkeypatch.setenv(fm.CACHE_ENV, "off")
        assert fm._cache_file() is None
        same(fresh(), built)
    finally:
        fm._cached.cache_clear()
