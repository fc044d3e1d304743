"""Speech-like facial motion and slow rigid head motion, deterministic for a seed.

Facial motion (the displacements the paper recovers in the head frame, section 4.2) is a weighted
sum of four per-marker displacement bases (head frame, mm): jaw opening, lip rounding, smile and
brow raise. Their weights in [0, 1] are smooth deterministic random processes: the jaw opens and
closes at a syllable rate of 3-6 Hz, the others vary more slowly. Ear markers carry no facial
motion. Rigid head motion is a slow yaw, pitch and translation about the head frame origin.
Frame 0 (time 0) is the neutral face at the rest pose; all motion ramps in smoothly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import MotionConfig
from .head import HeadModel

ACTIONS = ("jaw_open", "lip_round", "smile", "brow_raise")
JAW_PIVOT_MM = np.array([0.0, 8.0, 6.0])     # jaw hinge axis (along x) in the head frame


def _tangent(v: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Directions (N, 3) projected onto the skin tangent planes, keeping their length."""
    t = v - np.einsum("ij,ij->i", v, normals)[:, None] * normals
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    return np.where(norm > 0, t / np.where(norm > 0, norm, 1) * np.linalg.norm(
        v, axis=1, keepdims=True), 0)


def facial_bases(head: HeadModel, cfg: MotionConfig) -> np.ndarray:
    """Displacement bases (4, N, 3) in the head frame (mm) at full activation of each action."""
    p, n = head.neutral, head.normals
    names, regions, groups = head.names, head.regions, head.groups
    N = head.n
    B = np.zeros((len(ACTIONS), N, 3))
    corner = np.array([g == "lip_contour" and abs(x) > 25 for g, x in zip(groups, p[:, 0])])

    # jaw opening: rotation about the hinge axis, weighted per region
    w_jaw = np.array([{"lower_lip": 1.0, "lower_mouth": 0.85, "jaw": 1.0,
                       "upper_lip": 0.08}.get(r, 0.0) for r in regions])
    w_jaw[corner] = 0.5
    rel = p - JAW_PIVOT_MM
    chin = names.index("mouth_09")
    angle = cfg.jaw_open_mm / np.linalg.norm(rel[chin, 1:])
    c, s = np.cos(angle), np.sin(angle)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    B[0] = w_jaw[:, None] * (rel @ Rx.T - rel)

    # lip rounding: lips pucker toward the midline and protrude (-z)
    lips = np.array([g in ("lip_contour", "lip_surface") for g in groups])
    near = np.array([g == "mouth" for g in groups]) & (np.abs(p[:, 1] - 47) < 25)
    w_round = lips * 1.0 + near * 0.4
    d = np.stack([-0.35 * p[:, 0], np.zeros(N), -np.full(N, 6.0)], 1)
    B[1] = w_round[:, None] * d
    # smile: corners and cheeks pulled outward, up and back along the skin
    side = np.sign(p[:, 0])
    w_smile = corner * 1.0
    w_smile += np.array([g == "mouth" and abs(x) > 30 for g, x in zip(groups, p[:, 0])]) * 0.8
    w_smile += np.array([g == "lip_contour" and 12 < abs(x) < 25
                         for g, x in zip(groups, p[:, 0])]) * 0.5
    w_smile += np.array([g == "cheek" and y > 15 for g, y in zip(groups, p[:, 1])]) * 0.5
    w_smile += np.array([g == "cheek" and y <= 15 for g, y in zip(groups, p[:, 1])]) * 0.25
    v = np.stack([0.75 * side, -0.6 * np.ones(N), 0.3 * np.ones(N)], 1)
    B[2] = w_smile[:, None] * _tangent(v / np.linalg.norm(v, axis=1, keepdims=True), n)
    # brow raise: forehead moves up along the skin, most at the brows
    fore = np.array([g == "forehead" for g in groups])
    w_brow = fore * np.clip((p[:, 1] - p[fore, 1].min()) / np.ptp(p[fore, 1]), 0, 1) * 0.6 \
        + fore * 0.4
    B[3] = w_brow[:, None] * _tangent(np.tile([0.0, -1.0, 0.0], (N, 1)), n)

    for k, amp in enumerate((None, cfg.lip_round_mm, cfg.smile_mm, cfg.brow_raise_mm)):
        if amp is not None:
            B[k] *= amp / np.linalg.norm(B[k], axis=1).max()
    B[:, head.rigid] = 0.0
    return B


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


@dataclass(frozen=True)
class Motion:
    """The motion of one capture: call :meth:`weights` and :meth:`pose` at any time (s)."""

    cfg: MotionConfig
    bases: np.ndarray        # (4, N, 3)
    origin: np.ndarray       # (3,) head frame origin in the camera frame at rest
    params: dict             # random frequencies and phases drawn from the seed

    def ramp(self, t: float) -> float:
        return float(_smoothstep(t / self.cfg.ramp_s)) if self.cfg.ramp_s > 0 else 1.0

    def weights(self, t: float) -> np.ndarray:
        """Action weights (4,) in [0, 1] at time t (s)."""
        if not self.cfg.facial:
            return np.zeros(len(ACTIONS))
        q = self.params
        f_lo, f_hi = self.cfg.syllable_hz
        f0, df = (f_lo + f_hi) / 2, (f_hi - f_lo) / 2
        fm = q["jaw_mod_hz"]
        phase = f0 * t + df / (2 * np.pi * fm) * np.sin(2 * np.pi * fm * t + q["jaw_mod_phase"])
        envelope = 0.6 + 0.4 * np.sin(2 * np.pi * q["jaw_env_hz"] * t + q["jaw_env_phase"])
        jaw = envelope * 0.5 * (1 - np.cos(2 * np.pi * phase))
        slow = []
        for k in ("round", "smile", "brow"):
            (fa, fb), (pa, pb) = q[k + "_hz"], q[k + "_phase"]
            slow.append(0.5 + 0.5 * (0.6 * np.sin(2 * np.pi * fa * t + pa)
                                     + 0.4 * np.sin(2 * np.pi * fb * t + pb)))
        rnd, smile, brow = slow
        smile = smile * (1 - 0.7 * rnd)       # rounding and smiling are antagonists
        return self.ramp(t) * np.clip(np.array([jaw, rnd, smile, brow]), 0.0, 1.0)

    def displacement(self, t: float) -> np.ndarray:
        """Facial displacement (N, 3) in the head frame (mm) at time t."""
        return np.tensordot(self.weights(t), self.bases, axes=1)

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Head pose (R (3, 3), t (3,) mm): head frame -> camera frame at time t (s)."""
        if not self.cfg.rigid:
            return np.eye(3), self.origin.copy()
        q, c, r = self.params, self.cfg, self.ramp(t)
        w = 2 * np.pi * c.head_hz
        yaw = r * np.radians(c.yaw_deg) * np.sin(w * q["yaw_rate"] * t + q["yaw_phase"])
        pitch = r * np.radians(c.pitch_deg) * np.sin(w * q["pitch_rate"] * t + q["pitch_phase"])
        shift = r * c.translation_mm * np.sin(w * q["shift_rate"] * t + q["shift_phase"]) \
            * np.array([1.0, 0.6, 0.8])
        return _rot_y(yaw) @ _rot_x(pitch), self.origin + shift


def make_motion(head: HeadModel, cfg: MotionConfig, origin: np.ndarray, seed: int) -> Motion:
    """Draw the random frequencies and phases of a capture from ``seed``."""
    rng = np.random.default_rng([seed, 0x6d6f74])       # motion stream ("mot")
    two_pi = 2 * np.pi
    params = {
        "jaw_mod_hz": rng.uniform(0.3, 0.6), "jaw_mod_phase": rng.uniform(0, two_pi),
        "jaw_env_hz": rng.uniform(0.2, 0.5), "jaw_env_phase": rng.uniform(0, two_pi),
        "round_hz": tuple(rng.uniform(0.3, 1.2, 2)), "round_phase": tuple(rng.uniform(0, two_pi, 2)),
        "smile_hz": tuple(rng.uniform(0.2, 0.8, 2)), "smile_phase": tuple(rng.uniform(0, two_pi, 2)),
        "brow_hz": tuple(rng.uniform(0.3, 1.0, 2)), "brow_phase": tuple(rng.uniform(0, two_pi, 2)),
        "yaw_rate": rng.uniform(0.8, 1.25), "yaw_phase": rng.uniform(0, two_pi),
        "pitch_rate": rng.uniform(0.9, 1.6), "pitch_phase": rng.uniform(0, two_pi),
        "shift_rate": rng.uniform(0.6, 1.1, 3), "shift_phase": rng.uniform(0, two_pi, 3),
    }
    return Motion(cfg, facial_bases(head, cfg), np.asarray(origin, float), params)
