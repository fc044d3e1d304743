"""The animation stage core (paper section 5.2): facial motion -> the deformed face model.

Control points (section 5.2):

- **feature points**: the markers, attached to the model (:mod:`.attach`); their displacement is
  the facial motion (``FacialMotion.xyz_m - neutral_m``, head frame), taken into the model frame
  by the attachment's similarity (scale and rotation);
- **fixed points**: model vertices near the ears, on the crown, the back of the head and the
  bottom of the neck (``FaceModel.fixed_points``); they never move;
- **hypothetical points**: the jaw near the ears and along the mandible
  (``FaceModel.jaw_points``), moved by the jaw rule (:mod:`.jaw`) from the jaw tip; and the
  eyelids, moved by the blink process (:mod:`.blink`) along their eyeball.

Each control point acts only in its own region, through that region's eq. 17 interpolant; region
boundaries are blended over ``blend_band_mm`` along the mesh (:mod:`.rbf`). The whole deformation
is one precomputed matrix: vertices = neutral + W @ control displacements.

Missing markers (NaN this frame) never make the mesh jump: a missing marker's displacement is
estimated from the markers of its region that are present (eq. 17 over those and the region's
fixed points, factored once per mask and cached), and whenever a marker goes missing or comes
back, the difference between the displacement used last frame and the new target is kept as an
offset that decays with time constant ``missing_decay_s``. A marker missing from the first frame
starts at its estimate.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse import csr_matrix

from facecap_common.errors import FacecapError
from facecap_common.session import FACE_REGIONS, AnimationConfig
from facecap_common.stages import FaceMesh, FacialMotion

from .attach import Attachment
from .blink import BlinkProcess
from .face_model import FaceModel, rotate_about_x
from .jaw import JawPose, JawRule
from .rbf import RBFInterpolator, RegionalRBF, region_blend_weights

__all__ = ["Animator", "AnimationError", "jaw_tip_marker", "animate_sequence"]

DEFAULT_FRAME_S = 1.0 / 30.0    # time step assumed when stamps do not advance
#: regions whose lowest marker can stand for the jaw tip when no marker is in the jaw region
JAW_TIP_FALLBACK = ("lower_mouth", "lower_lip")


class AnimationError(FacecapError):
    """Facial motion that does not fit the animator (marker count) or a bad animation setting."""


def jaw_tip_marker(attachment: Attachment, neutral_m: np.ndarray) -> int | None:
    """Index of the marker taken as the jaw tip: the lowest (largest y) attached marker of the jaw
    region, else of the lower mouth / lower lip; None if there is none."""
    regions = np.asarray(attachment.regions)
    for group in (("jaw",), JAW_TIP_FALLBACK):
        cand = np.flatnonzero(np.isin(regions, group) & attachment.attached
                              & np.isfinite(neutral_m).all(axis=1))
        if len(cand):
            return int(cand[np.argmax(neutral_m[cand, 1])])
    return None


class Animator:
    """Facial motion -> :class:`~facecap_common.stages.FaceMesh` (paper 5.2).

    model: the face model; attachment: the markers on it (in the facial motion's marker order);
    config: :class:`~facecap_common.session.AnimationConfig`.
    """

    def __init__(self, model: FaceModel, attachment: Attachment,
                 config: AnimationConfig = AnimationConfig()):
        if config.rbf_scale_mm <= 0:
            raise AnimationError(f"animation.rbf_scale_mm: must be > 0, got {config.rbf_scale_mm}")
        if config.blink_duration_s <= 0:
            raise AnimationError(f"animation.blink_duration_s: must be > 0, got "
                                 f"{config.blink_duration_s}")
        self.model = model
        self.attachment = attachment
        self.config = config
        self.feature = np.flatnonzero(attachment.attached)           # markers that drive
        self.n_markers = attachment.n_markers
        feat_pts = attachment.points_m(model)[self.feature]
        feat_reg = np.array([FACE_REGIONS.index(attachment.regions[i]) for i in self.feature])
        fixed = np.asarray(model.fixed_points, int)
        jaw = np.asarray(model.jaw_points, int)
        self.n_feature, self.n_jaw = len(self.feature), len(jaw)
        membership = region_blend_weights(model.vertices, model.triangles, model.region,
                                          config.blend_band_mm)
        self.membership = membership
        # control points: [features | jaw hypothetical | fixed]; only the first two ever move.
        # A fixed point constrains every region whose blend reaches it, so it never moves.
        fx_vert, fx_reg = np.nonzero(membership[fixed] > 0)
        fixed_ctrl = fixed[fx_vert]
        ctrl = np.vstack([feat_pts, model.vertices[jaw], model.vertices[fixed_ctrl]])
        ctrl_reg = np.concatenate([feat_reg, np.full(len(jaw), FACE_REGIONS.index("jaw")),
                                   fx_reg]).astype(int)
        self.control_m, self.control_region = ctrl, ctrl_reg
        rbf = RegionalRBF(model.vertices, ctrl, ctrl_reg, membership, config.rbf_scale_mm,
                          mobility=model.mobility)
        n_moving = self.n_feature + self.n_jaw
        W = rbf.W[:, :n_moving].copy()
        W[fixed] = 0.0                   # eq. 17 already gives 0 there; drop the round-off
        # (V, n_moving), the per-frame map; sparse: a vertex sees only its region's (and its
        # blend band's) control points, ~13 % of the entries, and the still area none
        self.W = csr_matrix(W)
        self.W_full = rbf.W                                      # incl. the fixed points' columns
        self._fixed_ctrl = np.arange(n_moving, len(ctrl))
        # marker displacements: head frame of the subject -> model frame (scale and rotation)
        sim = attachment.similarity
        self._to_model = sim.scale * sim.R
        # jaw rule
        self.jaw_tip = jaw_tip_marker(attachment, attachment.points_m(model))
        self._tip_col = None if self.jaw_tip is None else \
            int(np.flatnonzero(self.feature == self.jaw_tip)[0])
        self.jaw_rule = None
        if self.jaw_tip is not None and len(jaw) and \
                {"jaw_hinge_left", "jaw_hinge_right"} <= set(model.landmarks):
            self.jaw_rule = JawRule(model.vertices[jaw], model.landmark("jaw_hinge_left"),
                                    model.landmark("jaw_hinge_right"), feat_pts[self._tip_col])
        # eyelids
        self.blink = BlinkProcess(config.blink_period_s, config.blink_duration_s,
                                  config.blink_seed)
        self._lid_ids = [np.concatenate([e.upper_lid, e.lower_lid]) for e in model.eyes]
        # missing-marker state
        self._used = None               # (n_feature, 3) displacements used last frame
        self._offset = np.zeros((self.n_feature, 3))
        self._present_prev = None
        self._stamp_prev = None
        self._estimators: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        # per region: the eq. 17 weights (missing x present of the region) by the region's
        # own presence mask (a new whole-face mask mostly repeats the masks of its regions)
        self._region_weights: dict[tuple[int, bytes], np.ndarray | None] = {}
        self.last_jaw: JawPose = JawPose(0.0, 1.0, False)

    # ---- missing markers -----------------------------------------------------------------
    def _estimator(self, present: np.ndarray):
        """For a mask of present features (n_feature,): (missing idx, present idx, E) with
        estimate[missing] = E @ d[present], per region from eq. 17 over the region's present
        features and fixed points (cached by mask)."""
        key = present.tobytes()
        hit = self._estimators.get(key)
        if hit is not None:
            return hit
        missing = np.flatnonzero(~present)
        pres = np.flatnonzero(present)
        E = np.zeros((len(missing), len(pres)))
        reg = self.control_region[:self.n_feature]
        fixed_reg = self.control_region[self._fixed_ctrl]
        fixed_pts = self.control_m[self._fixed_ctrl]
        for r in np.unique(reg[missing]):
            rows = np.flatnonzero(reg[missing] == r)
            cols = np.flatnonzero(reg[pres] == r)
            region_key = (int(r), present[reg == r].tobytes())
            if region_key in self._region_weights:
                w = self._region_weights[region_key]
            else:
                fx = fixed_pts[fixed_reg == r]
                centres = np.vstack([self.control_m[pres[cols]], fx])
                w = None if not len(centres) else \
                    RBFInterpolator(centres, self.config.rbf_scale_mm).weights(
                        self.control_m[missing[rows]])
                self._region_weights[region_key] = w
            if w is None:
                continue                  # nothing known in the region: estimate rest (0)
            E[np.ix_(rows, cols)] = w[:, :len(cols)]              # fixed points contribute 0
        hit = (missing, pres, E)
        self._estimators[key] = hit
        return hit

    def _feature_displacements(self, d_model: np.ndarray, dt: float) -> np.ndarray:
        """(n_feature, 3) displacements used this frame from measured ones (NaN where missing)."""
        present = np.isfinite(d_model).all(axis=1)
        target = np.where(present[:, None], d_model, 0.0)
        if not present.all():
            missing, pres, E = self._estimator(present)
            target[missing] = E @ target[pres]
        if self._used is None:
            self._offset[:] = 0.0
        else:
            self._offset *= np.exp(-dt / self.config.missing_decay_s) \
                if self.config.missing_decay_s > 0 else 0.0
            changed = present != self._present_prev
            # keep continuity where a marker went missing or came back
            self._offset[changed] = self._used[changed] - target[changed]
        used = target + self._offset
        self._used, self._present_prev = used, present
        return used

    # ---- one frame ---------------------------------------------------------------------
    def control_displacements(self, facial_motion: FacialMotion) -> np.ndarray:
        """(n_feature + n_jaw, 3) model-frame displacements of the moving control points."""
        xyz = np.asarray(facial_motion.xyz_m, float)
        neutral = np.asarray(facial_motion.neutral_m, float)
        if xyz.shape != (self.n_markers, 3) or neutral.shape != (self.n_markers, 3):
            raise AnimationError(f"facial motion has {xyz.shape[0] if xyz.ndim else 0} markers, "
                                 f"the attachment {self.n_markers}: is it the same session?")
        stamp = int(facial_motion.stamp_ns)
        dt = DEFAULT_FRAME_S if self._stamp_prev is None or stamp <= self._stamp_prev \
            else (stamp - self._stamp_prev) * 1e-9
        self._stamp_prev = stamp
        d = (xyz - neutral)[self.feature] @ self._to_model.T
        used = self._feature_displacements(d, dt)
        if self.jaw_rule is not None:
            jaw_d, self.last_jaw = self.jaw_rule.displacements(used[self._tip_col])
        else:
            jaw_d = np.zeros((self.n_jaw, 3))
        return np.vstack([used, jaw_d])

    def deform(self, control_displacements: np.ndarray, closure: float = 0.0) -> np.ndarray:
        """Vertices (V, 3) for moving-control displacements (n_feature + n_jaw, 3) and a lid
        closure in [0, 1]."""
        V = self.model.vertices + self.W @ control_displacements
        if closure > 0:
            for eye, ids in zip(self.model.eyes, self._lid_ids):
                shut = rotate_about_x(self.model.vertices[ids], eye.centre_m,
                                      -closure * self.model.lid_angle[ids])
                V[ids] += shut - self.model.vertices[ids]
        return V

    def update(self, facial_motion: FacialMotion) -> FaceMesh:
        """The face mesh of one frame of facial motion (markers in the attachment's order)."""
        ctrl = self.control_displacements(facial_motion)
        closure = self.blink.closure(int(facial_motion.stamp_ns) * 1e-9)
        V = self.deform(ctrl, closure)
        return FaceMesh(frame=int(facial_motion.frame), stamp_ns=int(facial_motion.stamp_ns),
                        vertices_m=V, eye_closure=np.array([closure, closure]),
                        jaw_angle_rad=float(self.last_jaw.angle_rad))


def animate_sequence(motions, regions, names, config: AnimationConfig = AnimationConfig(),
                     model: FaceModel | None = None, attachment: Attachment | None = None
                     ) -> tuple[np.ndarray, np.ndarray, Attachment]:
    """The offline driver: FacialMotion frames (an iterable, session marker order) -> (vertices
    (F, V, 3), stamps_ns (F,), attachment); the markers are attached from the first frame's
    neutral positions unless ``attachment`` is given. For ``export_glb`` / ``export_obj``."""
    from .attach import attach_markers
    from .face_model import generic_model

    model = generic_model() if model is None else model
    animator, frames, stamps = None, [], []
    for m in motions:
        if animator is None:
            att = attachment if attachment is not None else \
                attach_markers(model, m.neutral_m, regions, names)
            animator = Animator(model, att, config)
        mesh = animator.update(m)
        frames.append(mesh.vertices_m)
        stamps.append(mesh.stamp_ns)
    if animator is None:
        raise AnimationError("no facial motion frames to animate")
    return np.array(frames), np.array(stamps, np.int64), animator.attachment
