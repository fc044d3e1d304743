"""ARKit's 52 blendshapes as displacement fields on the face model, and the per-frame solver.

**Basis** (:func:`arkit_basis`). Each ARKit shape at full activation is a displacement field
(V, 3) over the face model's vertices (:mod:`.face_model`, head frame, metres), defined
procedurally from the model's regions and landmarks so that it exists on any model with the
generic model's labels: ``jawOpen`` rotates the jaw, lower lip and chin about the axis through
the two jaw hinges; ``mouthSmileLeft`` pulls the subject's left mouth corner up, out and back;
``browInnerUp`` lifts the inner brows and the forehead above them; ``eyeBlinkLeft`` turns the lid
vertices onto the closed lid (the model's ``lid_angle``); ``eyeLook*`` turn the eyeballs; and so
on (:data:`SHAPE_NOTES`). ``tongueOut`` is zero (the model has no tongue).

**Marker basis** (:func:`marker_basis`). Sampling the fields at the markers' attachment points
(:meth:`.attach.Attachment.sample`) and turning them into the markers' head frame (the inverse of
the attachment's similarity) gives, for any session's marker set, the basis matrix
B (N, 3, 52): marker n moves by ``B[n] @ w`` for weights w. Shapes that move no marker by at least
:data:`OBSERVABLE_MM` at full activation (the eye gaze, the tongue, and the lids when no marker
sits on them) are unobservable for that marker set.

**Solver** (:class:`BlendshapeSolver`, the stage core). Per frame, with d the markers'
displacement from neutral in the head frame (``FacialMotion.displacement_m``, the attached
markers only)::

    min_w ||B w - d||^2 + lambda ||w||^2 + mu ||w - w_prev||^2   s.t.  0 <= w <= 1

(lengths in millimetres, so lambda and mu are in mm^2 per unit weight^2). A marker without a
position this frame (occluded: NaN) gives no measurement: for up to ``hold_frames`` frames its
rows hold the displacement the previous weights predict for it (``B w_prev``), so a shape only it
observes keeps its weight instead of jumping or decaying while the other shapes follow the
markers seen; a marker unseen for longer drops out of the system until it is seen again. The
normal matrix H = B_k^T B_k + (lambda + mu) I of the kept rows therefore changes only when a
marker is lost for good or comes back (cached per pattern); the bounded
problem is solved by a primal active-set method (Nocedal & Wright, Numerical Optimization,
algorithm 16.3, for box constraints) warm-started from the previous frame's weights, which takes a
few small linear solves per frame (scipy's ``lsq_linear`` is the fallback should it not converge).
Unobservable shapes stay 0; the two eyeBlink weights may be given by another source (the
animator's eyelids) and are then held at those values. An optional sparsity term
(``sparsity_mm2 * sum(w)``, off by default) trades a bias of sparsity / energy per shape for less
cross-talk between near-collinear shapes (docs/streaming.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from facecap_common.stages import Blendshapes, FacialMotion

from .arkit import ARKIT_NAMES, BLINK_NAMES, N_SHAPES

MM = 1e-3

# ---- solver defaults (see BlendshapeConfig) ------------------------------------------------
#: lambda: pulls weights toward 0; small against a shape's energy (12 to 9400 mm^2 on the rig:
#: a bias below 0.01), it resolves the exact antagonist degeneracies (jawLeft + jawRight).
LAMBDA_MM2 = 0.03
#: mu: temporal smoothness; a weight change of 0.1 costs as much as a 0.1 * sqrt(mu) mm residual
#: on one coordinate: it damps noise without lagging real motion (a lag of mu / energy).
MU_MM2 = 1.0
#: sparsity: a linear cost per unit weight (mm^2); 0 keeps the solution unbiased.
SPARSITY_MM2 = 0.0
#: How long (frames) an unseen marker is held at its predicted displacement before it drops
#: out: longer than a hand passing in front of the lips (the rig's finger: 8 frames).
HOLD_FRAMES = 15
#: Marker patterns (which ones are held or dropped) whose normal matrix is kept.
H_CACHE_SIZE = 16
#: A shape is observable for a marker set when it moves some marker by at least this.
OBSERVABLE_MM = 0.5
#: Primal-dual active-set iterations before switching to the primal method.
PDAS_ITERATIONS = 8
#: Active-set iterations before giving up and using scipy's bounded least squares.
MAX_ACTIVE_SET_ITERATIONS = 100
BOUND_TOL = 1e-12


@dataclass(frozen=True)
class BlendshapeConfig:
    """Weights of the solver's regularisers (mm^2 per unit weight^2; sparsity per unit weight)
    and the observability threshold (mm)."""

    lambda_mm2: float = LAMBDA_MM2
    mu_mm2: float = MU_MM2
    sparsity_mm2: float = SPARSITY_MM2
    hold_frames: int = HOLD_FRAMES
    observable_mm: float = OBSERVABLE_MM


# ============================================================================ the basis fields
# Magnitudes at full activation (mm): the extreme of each action on an adult face.
JAW_OPEN_CHIN_MM = 25.0      # chin travel of a wide-open jaw
JAW_SHIFT_MM = 6.0           # jawForward / jawLeft / jawRight
LIP_PROTRUDE_MM = 7.0        # mouthPucker / mouthFunnel
SMILE_MM = 10.0              # mouth corner travel of a full smile
CORNER_MM = 6.0              # frown, dimple, stretch
LIP_MM = 5.0                 # roll, shrug, press, lower-down, upper-up, close
MOUTH_SHIFT_MM = 6.0         # mouthLeft / mouthRight
BROW_MM = 8.0                # brow raise / lower
CHEEK_MM = 4.0               # cheekPuff / cheekSquint, noseSneer
EYE_LOOK_RAD = np.radians(25.0)
# Falloffs (mm): Gaussian widths of the regions each shape moves.
CORNER_SIGMA_MM = (11.0, 10.0)
BROW_SIGMA_MM = (12.0, 14.0)
FRONT_Z_MM = (-30.0, 20.0)   # the front of the face: z below -30 mm, blending over 20 mm
LIP_EDGE_SIGMA_MM = 4.5      # width of the lips' free edge (what rolls in)

SHAPE_NOTES = {
    "eyeBlink*": "lid vertices turned onto the closed lid (the model's lid_angle)",
    "eyeSquint*": "lower lid turned 40 % closed, skin under the eye up",
    "eyeWide*": "upper lid turned 30 % further open",
    "eyeLook*": "eyeball turned 25 deg (up/down about x, in/out about y); no marker sees it",
    "jawOpen": "jaw, lower lip, lower mouth (and the lower cheeks in part) rotated about the "
               "jaw-hinge axis, chin moving 25 mm",
    "jawForward/Left/Right": "the same vertices shifted 6 mm forward / to the subject's side",
    "mouthClose": "lower lip up, upper lip down (lips closed over an open jaw)",
    "mouthFunnel": "lips forward 7 mm, opened vertically, corners slightly in",
    "mouthPucker": "lips forward 7 mm and gathered toward the midline",
    "mouthLeft/Right": "mouth shifted 6 mm to the subject's side",
    "mouthSmile*": "corner up, out and back 10 mm, cheek lifted",
    "mouthFrown*": "corner down 6 mm", "mouthDimple*": "corner back and out",
    "mouthStretch*": "corner out and down",
    "mouthRoll*": "lip rolled in (back and toward the other lip)",
    "mouthShrug*": "lip pushed up", "mouthPress*": "lips pressed together on that side",
    "mouthLowerDown*": "lower lip down on that side", "mouthUpperUp*": "upper lip up on that side",
    "browDown*": "brow down and in", "browInnerUp": "inner brows and central forehead up",
    "browOuterUp*": "outer brow up", "cheekPuff": "cheeks out", "cheekSquint*": "cheek up",
    "noseSneer*": "side of the nose up", "tongueOut": "zero (no tongue on the model)",
}


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _rotate(points: np.ndarray, pivot: np.ndarray, axis: np.ndarray, angle) -> np.ndarray:
    """Points (M, 3) rotated about ``axis`` through ``pivot`` by ``angle`` (scalar or (M,))
    (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    q = points - pivot
    a = np.asarray(angle, float).reshape(-1, 1)
    c, s = np.cos(a), np.sin(a)
    return pivot + q * c + np.cross(k, q) * s + k * (q @ k)[:, None] * (1 - c)


def arkit_fields(model) -> np.ndarray:
    """(52, V, 3) displacement fields (metres, head frame) of the ARKit shapes on ``model``
    (a :class:`~.face_model.FaceModel` with the generic model's regions and landmarks)."""
    P = model.vertices / MM                       # mm
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    V = len(P)
    reg = {name: model.region_mask(name).astype(float) for name in (
        "jaw", "lower_mouth", "lower_lip", "upper_lip", "upper_mouth", "left_cheek",
        "right_cheek", "nose", "left_eye", "right_eye", "forehead")}
    ball = np.zeros(V, bool)
    ball[model.eyeball_vertices] = True
    mob = np.where(ball, 0.0, model.mobility)
    front = _smoothstep((FRONT_Z_MM[0] - z) / FRONT_Z_MM[1]) * mob
    sign = {"Left": 1.0, "Right": -1.0}
    lm = {k: model.landmark(k) / MM for k in model.landmarks}
    corner = {"Left": lm["mouth_corner_left"], "Right": lm["mouth_corner_right"]}
    mouth_y = 0.5 * (corner["Left"][1] + corner["Right"][1])
    half_width = 0.5 * abs(corner["Left"][0] - corner["Right"][0])

    def gauss(cx, cy, sx, sy):
        return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))

    def bump(cx, cy, sx, sy):
        return gauss(cx, cy, sx, sy) * front

    def vec(weight, v):
        return weight[:, None] * np.asarray(v, float)[None, :]

    F = {n: np.zeros((V, 3)) for n in ARKIT_NAMES}

    # ---- jaw: rotation about the hinge axis ------------------------------------------------
    pivot = 0.5 * (lm["jaw_hinge_left"] + lm["jaw_hinge_right"])
    axis = lm["jaw_hinge_left"] - lm["jaw_hinge_right"]             # +x: opening turns down
    below = _smoothstep((y - mouth_y) / 15.0)
    cheeks = reg["left_cheek"] + reg["right_cheek"]
    # the mouth corners (on both lips) follow the jaw about halfway, the upper lip a little
    at_corner = _smoothstep((np.abs(x) - (half_width - 10.0)) / 10.0)
    w_jaw = (reg["jaw"] + reg["lower_mouth"] + reg["lower_lip"] * (1.0 - 0.5 * at_corner)
             + reg["upper_lip"] * (0.05 + 0.45 * at_corner) + 0.7 * below * cheeks) * mob
    chin = lm["chin"] - pivot
    r_chin = np.linalg.norm(chin - (chin @ axis) * axis / (axis @ axis))
    angle = JAW_OPEN_CHIN_MM / r_chin
    F["jawOpen"] = w_jaw[:, None] * (_rotate(P, pivot, axis, angle) - P)
    F["jawForward"] = vec(w_jaw, [0, 0, -JAW_SHIFT_MM])
    F["jawLeft"] = vec(w_jaw, [JAW_SHIFT_MM, 0, 0])
    F["jawRight"] = vec(w_jaw, [-JAW_SHIFT_MM, 0, 0])

    # ---- lips ---------------------------------------------------------------------------
    taper = _smoothstep((half_width + 4.0 - np.abs(x)) / 8.0)      # fades past the corners
    upper = reg["upper_lip"] * taper * front
    lower = reg["lower_lip"] * taper * front
    lips = upper + lower
    near = (reg["upper_mouth"] + reg["lower_mouth"]) * bump(0.0, mouth_y, 25.0, 18.0)
    # profiles across the lips: the centre (closing), the free edge at the slit (rolling in)
    centre = np.clip(1.0 - (x / half_width) ** 2, 0.0, 1.0)
    edge = np.exp(-0.5 * ((y - mouth_y) / LIP_EDGE_SIGMA_MM) ** 2)
    F["mouthClose"] = vec(lower * centre, [0, -LIP_MM * 1.6, 0]) \
        + vec(upper * centre, [0, 0.4 * LIP_MM, 0])
    F["mouthFunnel"] = (vec(lips + 0.4 * near, [0, 0, -LIP_PROTRUDE_MM])
                        + vec(upper, [0, -0.5 * LIP_MM, 0]) + vec(lower, [0, 0.5 * LIP_MM, 0])
                        + np.stack([-0.15 * x * lips, 0 * x, 0 * x], 1))
    F["mouthPucker"] = (vec(lips + 0.4 * near, [0, 0, -LIP_PROTRUDE_MM])
                        + vec(upper, [0, 0.2 * LIP_MM, 0]) + vec(lower, [0, -0.2 * LIP_MM, 0])
                        + np.stack([-0.35 * x * (lips + 0.4 * near), 0 * x, 0 * x], 1))
    mouth_area = bump(0.0, mouth_y, half_width + 8.0, 18.0) \
        * (reg["upper_lip"] + reg["lower_lip"] + reg["upper_mouth"] + reg["lower_mouth"])
    F["mouthLeft"] = vec(mouth_area, [MOUTH_SHIFT_MM, 0, 0])
    F["mouthRight"] = vec(mouth_area, [-MOUTH_SHIFT_MM, 0, 0])
    F["mouthRollLower"] = vec(lower * edge, [0, -0.4 * LIP_MM, LIP_MM])
    F["mouthRollUpper"] = vec(upper * edge, [0, 0.4 * LIP_MM, LIP_MM])
    chin_area = bump(0.0, lm["chin"][1] - 10.0, 18.0, 12.0) * (reg["lower_mouth"] + reg["jaw"])
    F["mouthShrugLower"] = vec(lower + chin_area, [0, -0.8 * LIP_MM, -0.4 * LIP_MM])
    philtrum = reg["upper_mouth"] * bump(0.0, mouth_y - 15.0, 12.0, 8.0)
    F["mouthShrugUpper"] = vec(upper + philtrum, [0, -0.6 * LIP_MM, -0.3 * LIP_MM])
    for s in ("Left", "Right"):
        c = corner[s]
        g = bump(c[0], c[1], *CORNER_SIGMA_MM)
        cheek = bump(sign[s] * 42.0, 15.0, 14.0, 14.0) * reg[f"{s.lower()}_cheek"]
        out = sign[s]
        smile = np.array([0.55 * out, -0.65, 0.5])
        F[f"mouthSmile{s}"] = vec(g, SMILE_MM * smile / np.linalg.norm(smile)) \
            + vec(cheek, [0.0, -0.3 * SMILE_MM, -0.1 * SMILE_MM])
        F[f"mouthFrown{s}"] = vec(g, [0.2 * out * CORNER_MM, CORNER_MM, 0.1 * CORNER_MM])
        F[f"mouthDimple{s}"] = vec(bump(c[0], c[1], 8.0, 8.0),
                                   [0.6 * out * CORNER_MM, 0, 0.8 * CORNER_MM])
        stretch = bump(c[0], c[1] + 6.0, 12.0, 14.0)
        F[f"mouthStretch{s}"] = vec(stretch, [0.8 * out * CORNER_MM, 0.6 * CORNER_MM,
                                              0.2 * CORNER_MM])
        near_corner = gauss(c[0] * 0.75, mouth_y, 7.0, 10.0)
        F[f"mouthPress{s}"] = vec(upper * near_corner, [0, 0.4 * LIP_MM, 0.3 * LIP_MM]) \
            + vec(lower * near_corner, [0, -0.4 * LIP_MM, 0.3 * LIP_MM])
        part = gauss(out * 0.45 * half_width, mouth_y, 0.35 * half_width, 30.0)
        F[f"mouthLowerDown{s}"] = vec(lower * part, [0, LIP_MM * 1.2, -0.2 * LIP_MM])
        F[f"mouthUpperUp{s}"] = vec(upper * part, [0, -LIP_MM * 1.2, -0.2 * LIP_MM])

    # ---- brows, cheeks, nose --------------------------------------------------------------
    brow_y = 0.5 * (lm["brow_left"][1] + lm["brow_right"][1])
    upper_face = reg["forehead"] + reg["left_eye"] + reg["right_eye"]
    inner = (bump(15.0, brow_y - 6.0, *BROW_SIGMA_MM) + bump(-15.0, brow_y - 6.0, *BROW_SIGMA_MM))
    F["browInnerUp"] = vec(np.minimum(inner, 1.0) * upper_face, [0, -BROW_MM, 0])
    for s in ("Left", "Right"):
        out = sign[s]
        F[f"browOuterUp{s}"] = vec(bump(out * 38.0, brow_y - 4.0, *BROW_SIGMA_MM) * upper_face,
                                   [0, -BROW_MM, 0])
        F[f"browDown{s}"] = vec(bump(out * 24.0, brow_y, 14.0, 10.0) * upper_face,
                                [-0.3 * out * BROW_MM, 0.7 * BROW_MM, 0])
        cheek = reg[f"{s.lower()}_cheek"]
        F[f"cheekSquint{s}"] = vec(bump(out * 42.0, 0.0, 12.0, 10.0) * cheek,
                                   [0, -CHEEK_MM, -0.25 * CHEEK_MM])
        F[f"noseSneer{s}"] = vec(bump(out * 10.0, 5.0, 7.0, 8.0) * (reg["nose"] + cheek),
                                 [0, -CHEEK_MM, -0.25 * CHEEK_MM])
    puff = bump(45.0, 25.0, 15.0, 18.0) + bump(-45.0, 25.0, 15.0, 18.0)
    F["cheekPuff"] = np.stack([np.sign(x) * CHEEK_MM * puff, 0 * x, -0.75 * CHEEK_MM * puff], 1)

    # ---- eyes: lids and eyeballs (rotations about the eyeball centre) ---------------------
    for eye in model.eyes:
        s = "Left" if eye.side == "left" else "Right"
        c = eye.centre_m / MM
        lid = np.concatenate([eye.upper_lid, eye.lower_lid])
        a = model.lid_angle[lid]
        xa = np.array([1.0, 0, 0])
        F[f"eyeBlink{s}"][lid] = _rotate(P[lid], c, xa, -a) - P[lid]
        lo = eye.lower_lid
        F[f"eyeSquint{s}"][lo] = _rotate(P[lo], c, xa, -0.4 * model.lid_angle[lo]) - P[lo]
        F[f"eyeSquint{s}"] += vec(bump(c[0], c[1] + 14.0, 8.0, 5.0), [0, -0.5 * CHEEK_MM, 0])
        up = eye.upper_lid
        F[f"eyeWide{s}"][up] = _rotate(P[up], c, xa, 0.3 * model.lid_angle[up]) - P[up]
        b = eye.eyeball
        ya = np.array([0, 1.0, 0])
        # looking up turns the front of the eyeball (-z) toward -y: about +x by a negative angle
        F[f"eyeLookUp{s}"][b] = _rotate(P[b], c, xa, -EYE_LOOK_RAD) - P[b]
        F[f"eyeLookDown{s}"][b] = _rotate(P[b], c, xa, EYE_LOOK_RAD) - P[b]
        # looking in (toward the nose): the front swings toward the midline; out: away from it.
        # About +y by a positive angle the front (-z) swings toward -x.
        toward_mid = 1.0 if s == "Left" else -1.0
        F[f"eyeLookIn{s}"][b] = _rotate(P[b], c, ya, toward_mid * EYE_LOOK_RAD) - P[b]
        F[f"eyeLookOut{s}"][b] = _rotate(P[b], c, ya, -toward_mid * EYE_LOOK_RAD) - P[b]
    return np.stack([F[n] for n in ARKIT_NAMES]) * MM


@dataclass(frozen=True)
class ArkitBasis:
    """The 52 ARKit displacement fields of a face model: fields_m (52, V, 3), metres."""

    model_name: str
    names: tuple
    fields_m: np.ndarray


def arkit_basis(model) -> ArkitBasis:
    """The ARKit basis of ``model`` (the generic model's is cached: :func:`generic_basis`)."""
    return ArkitBasis(model.name, ARKIT_NAMES, arkit_fields(model))


@lru_cache(maxsize=1)
def generic_basis() -> ArkitBasis:
    from .face_model import generic_model
    return arkit_basis(generic_model())


# ============================================================================ the marker basis
@dataclass(frozen=True)
class MarkerBasis:
    """B_m (N, 3, K) metres: marker n (session order) moves by ``B_m[n] @ w``, in the markers'
    head frame; NaN rows for markers that are not on the model (ear, ruler). names (K,)."""

    names: tuple
    B_m: np.ndarray

    @property
    def attached(self) -> np.ndarray:
        return np.isfinite(self.B_m).all(axis=(1, 2))


def marker_basis(basis: ArkitBasis, attachment) -> MarkerBasis:
    """The fields sampled at the attachment points (:meth:`~.attach.Attachment.sample`), turned
    into the markers' frame (x_model = s R x_marker + t, so a displacement maps back as
    R^T v / s)."""
    sampled = attachment.sample(basis.fields_m)                        # (K, N, 3) model frame
    sim = attachment.similarity
    in_marker = sampled @ sim.R / sim.scale                            # (K, N, 3)
    return MarkerBasis(tuple(basis.names), np.transpose(in_marker, (1, 2, 0)).copy())


# ============================================================================ the solver
def _primal_dual_active_set(H, g, x0, lower, upper, max_iter):
    """Primal-dual active set for box constraints (Hintermueller, Ito & Kunisch, SIAM J. Optim.
    13(3), 2002), scaled by diag(H): a bound is active where the scaled step x - grad / H_ii
    would cross it. When the active sets repeat, the point satisfies the KKT conditions
    (x strictly inside on the free set, multipliers of the right sign on the bounds). Returns
    (x, iterations) or (None, max_iter) when the sets did not settle."""
    c = np.diag(H)
    x = np.clip(x0, lower, upper)
    lam = H @ x - g
    prev_lo = prev_hi = None
    for it in range(max_iter):
        t = x - lam / c
        lo, hi = t <= lower, t >= upper
        if prev_lo is not None and np.array_equal(lo, prev_lo) and np.array_equal(hi, prev_hi):
            return x, it
        prev_lo, prev_hi = lo, hi
        x = np.where(lo, lower, np.where(hi, upper, 0.0))
        active = lo | hi
        free, bound = np.flatnonzero(~active), np.flatnonzero(active)
        if len(free):
            Hf = H[free]
            x[free] = np.linalg.solve(Hf[:, free], g[free] - Hf[:, bound] @ x[bound])
        lam = H @ x - g
        lam[free] = 0.0
    return None, max_iter


def solve_box_qp(H: np.ndarray, g: np.ndarray, x0: np.ndarray, lower: float = 0.0,
                 upper: float = 1.0, max_iter: int = MAX_ACTIVE_SET_ITERATIONS
                 ) -> tuple[np.ndarray, int]:
    """min 1/2 x^T H x - g^T x subject to lower <= x <= upper, H (K, K) positive definite.

    First the primal-dual active set method from ``x0`` (usually 2-3 linear solves, however
    many bounds change); should its sets not settle within :data:`PDAS_ITERATIONS`, the primal
    active set method (below), which always terminates, from where it got. Returns
    (x, iterations); iterations = -1 when ``max_iter`` was reached (x feasible, not optimal).
    """
    x, it = _primal_dual_active_set(H, g, np.asarray(x0, float), lower, upper, PDAS_ITERATIONS)
    if x is not None:
        return x, it
    x, more = _primal_active_set(H, g, x0, lower, upper, max_iter)
    return x, (-1 if more < 0 else it + more)


def _primal_active_set(H: np.ndarray, g: np.ndarray, x0: np.ndarray, lower: float,
                       upper: float, max_iter: int) -> tuple[np.ndarray, int]:
    """Primal active set (Nocedal & Wright algorithm 16.3, for bounds) from the feasible start
    ``x0`` (K,), whose variables at a bound form the initial working set. Each iteration moves
    toward the minimiser of the free variables (one K_free x K_free solve) as far as the bounds
    allow, adding the blocking bound; at a minimiser it releases every bound whose multiplier
    has the wrong sign at once (the step to the new subspace minimiser still descends, H being
    positive definite). Returns (x, iterations); iterations = -1 when ``max_iter`` was reached
    (x is then feasible, not optimal).
    """
    x = np.clip(np.asarray(x0, float), lower, upper)
    at_lo = x <= lower + BOUND_TOL
    at_hi = x >= upper - BOUND_TOL
    x[at_lo], x[at_hi] = lower, upper
    for it in range(max_iter):
        free = np.flatnonzero(~(at_lo | at_hi))
        grad = H @ x - g
        if len(free):
            step = np.linalg.solve(H[free][:, free], -grad[free])
        if not len(free) or np.abs(step).max() <= 1e-12:
            # a minimiser on the working set: release the bounds with negative multipliers
            wrong = (at_lo & (grad < -1e-10)) | (at_hi & (grad > 1e-10))
            if not wrong.any():
                return x, it + 1
            at_lo &= ~wrong
            at_hi &= ~wrong
            continue
        xf = x[free]
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step < 0, (lower - xf) / step,
                            np.where(step > 0, (upper - xf) / step, np.inf))
        k = int(np.argmin(room))
        if room[k] >= 1.0:
            x[free] = xf + step
            continue
        x[free] = xf + room[k] * step
        idx = free[k]
        if step[k] < 0:
            x[idx], at_lo[idx] = lower, True
        else:
            x[idx], at_hi[idx] = upper, True
    return x, -1


@dataclass
class SolverStats:
    """Counters of a solver (diagnostics, benches)."""

    frames: int = 0
    iterations: int = 0          # active-set iterations in all
    fallbacks: int = 0           # frames solved by scipy lsq_linear instead
    rows_dropped: int = 0        # marker-frames without a position (held, then dropped)
    residual_mm: float = float("nan")   # RMS residual of the last frame over the markers seen
    last_iterations: int = 0


class BlendshapeSolver:
    """Facial motion -> ARKit-52 weights, one frame at a time (see the module docstring).

    ``basis`` is a :class:`MarkerBasis` for the session's markers (any (N, 3, K) basis matrix
    works: the solver does not depend on how it was made).
    """

    def __init__(self, basis: MarkerBasis, config: BlendshapeConfig = BlendshapeConfig()):
        self.config = config
        self.names = tuple(basis.names)
        B = np.asarray(basis.B_m, float) / MM                            # (N, 3, K) mm
        self.n_markers, _, self.n_shapes = B.shape
        self.attached = np.isfinite(B).all(axis=(1, 2))
        B = np.where(self.attached[:, None, None], B, 0.0)
        reach = np.linalg.norm(B, axis=1).max(axis=0)                    # (K,) mm
        self.observable = reach >= config.observable_mm
        self._blink = np.array([self.names.index(n) for n in BLINK_NAMES if n in self.names])
        self._B = B
        self._Ba = B[self.attached].reshape(-1, self.n_shapes)           # (3 N_a, K) mm
        self._l1 = np.full(self.n_shapes, config.sparsity_mm2)
        self._cache: dict[bytes, tuple] = {}    # per set of free shapes (blink given or not)
        self.weights = np.zeros(self.n_shapes)
        self._unseen = np.zeros(int(self.attached.sum()), int)   # frames since last seen
        self.stats = SolverStats()

    @classmethod
    def for_markers(cls, attachment, basis: ArkitBasis | None = None,
                    config: BlendshapeConfig = BlendshapeConfig()) -> "BlendshapeSolver":
        """The solver of a session's markers attached to the model (default: generic basis)."""
        return cls(marker_basis(basis or generic_basis(), attachment), config)

    def reset(self) -> None:
        self.weights = np.zeros(self.n_shapes)
        self._unseen[:] = 0

    def _system(self, variables: np.ndarray, kept: np.ndarray):
        """(rows (3 N_kept, K_var), H (K_var, K_var)) for the free shapes ``variables`` and the
        attached markers ``kept`` (seen or held), cached per pattern."""
        key = variables.tobytes() + kept.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            Bk = self._Ba.reshape(-1, 3, self.n_shapes)[kept][:, :, variables]
            Bk = Bk.reshape(-1, int(variables.sum()))
            c = self.config
            if len(self._cache) >= H_CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            hit = self._cache[key] = (Bk, Bk.T @ Bk + (c.lambda_mm2 + c.mu_mm2)
                                      * np.eye(Bk.shape[1]))
        return hit

    def solve(self, displacement_m: np.ndarray, blink=None) -> np.ndarray:
        """(K,) weights of one frame's displacement (N, 3) metres (NaN rows: no position).

        A marker without a position (occluded, lost) gives no measurement: for up to
        ``config.hold_frames`` frames its rows hold the displacement the previous weights predict
        for it, so a short occlusion moves no weight; after that it drops out of the system
        until it is seen again (a marker the rig never shows must not hold the face back).
        """
        d = np.asarray(displacement_m, float)[self.attached] / MM           # (N_a, 3) mm
        seen = np.isfinite(d).all(axis=1)
        self._unseen = np.where(seen, 0, self._unseen + 1)
        kept = seen | (self._unseen <= self.config.hold_frames)
        variables = self.observable.copy()
        fixed = np.zeros(self.n_shapes)
        if blink is not None and len(self._blink):
            fixed[self._blink] = np.clip(np.asarray(blink, float), 0.0, 1.0)
            variables[self._blink] = False
        w = np.where(variables, 0.0, fixed)
        self.stats.frames += 1
        self.stats.rows_dropped += int((~seen).sum())
        if seen.any() and variables.any():
            if not seen.all():
                predicted = (self._Ba @ self.weights).reshape(-1, 3)
                d = np.where(seen[:, None], d, predicted)
            d = d[kept]
            target = d.reshape(-1)
            if blink is not None and len(self._blink):
                Bb = self._Ba.reshape(-1, 3, self.n_shapes)[kept][:, :, self._blink]
                target = target - Bb.reshape(-1, len(self._blink)) @ fixed[self._blink]
            Bk, H = self._system(variables, kept)
            g = Bk.T @ target + self.config.mu_mm2 * self.weights[variables] \
                - self._l1[variables]
            x, it = solve_box_qp(H, g, self.weights[variables])
            if it < 0:
                x = self._fallback(H, g)
                self.stats.fallbacks += 1
            else:
                self.stats.iterations += it
            self.stats.last_iterations = it
            w[variables] = x
            r = (Bk @ x - target).reshape(-1, 3)[seen[kept]]
            self.stats.residual_mm = float(np.sqrt(np.mean(r * r)))
        else:
            w[variables] = self.weights[variables]       # nothing seen: hold
        self.weights = w
        return w.copy()

    @staticmethod
    def _fallback(H: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The same problem as bounded least squares: H = L L^T, ||L^T x - L^-1 g||^2."""
        from scipy.optimize import lsq_linear
        L = np.linalg.cholesky(H)
        b = np.linalg.solve(L, g)
        return lsq_linear(L.T, b, bounds=(0.0, 1.0), method="bvls").x

    def update(self, motion: FacialMotion, blink=None) -> Blendshapes:
        """The stage step: one frame's :class:`FacialMotion` (and optionally the eyeBlinkLeft,
        eyeBlinkRight weights from another source) -> :class:`Blendshapes` with its stamp."""
        w = self.solve(motion.displacement_m, blink)
        return Blendshapes(motion.frame, motion.stamp_ns, self.names, w)


__all__ = ["ARKIT_NAMES", "N_SHAPES", "BlendshapeConfig", "ArkitBasis", "arkit_basis",
           "arkit_fields", "generic_basis", "MarkerBasis", "marker_basis", "solve_box_qp",
           "BlendshapeSolver"]
