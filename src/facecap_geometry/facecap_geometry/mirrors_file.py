"""``mirrors.yaml``: the mirror planes of a run, so a rig that has not moved needs no new estimate.

    facecap_mirrors: 1
    method: refined               # how the planes were estimated (linear | refined | file)
    frames: 30                    # frames they were estimated from
    mirrors:
      mirror_left:  {u: [0.9135, 0.0, -0.4067], d_mm: -322.78, residual_px: 0.43}
      mirror_right: {u: [-0.9135, 0.0, -0.4067], d_mm: -322.78, residual_px: 0.44}

Each plane is ``u . x = d`` in the camera optical frame (paper eq. 4): u unit with c < 0, d in
millimetres (negative: the camera is on the side u points to), residual the RMS reprojection
residual (px) of that mirror view over the frames used. Loading refuses a malformed file with
one line naming the key.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from facecap_common.errors import FacecapError
from facecap_common.outputs import write_atomic
from facecap_common.session import VIEWS
from facecap_common.stages import Mirror
from facecap_common.yamlfile import read_facecap_file

FORMAT_VERSION = 1
#: A normal whose length differs from 1 by more than this is refused (a hand-edited typo).
UNIT_TOLERANCE = 1e-3


class MirrorsFileError(FacecapError):
    """A mirrors.yaml file is missing or malformed."""


def mirrors_dict(mirrors, method: str, frames: int) -> dict:
    return {"facecap_mirrors": FORMAT_VERSION, "method": method, "frames": int(frames),
            "mirrors": {m.view: {"u": [round(float(v), 9) for v in m.u],
                                 "d_mm": round(1000.0 * float(m.d_m), 6),
                                 "residual_px": None if not np.isfinite(m.residual_px)
                                 else round(float(m.residual_px), 4)}
                        for m in mirrors}}


def save_mirrors(path, mirrors, method: str, frames: int) -> None:
    path = Path(path)
    text = "# facecap mirror planes u . x = d (camera optical frame, d in mm)\n" + \
        yaml.safe_dump(mirrors_dict(mirrors, method, frames), sort_keys=False,
                       default_flow_style=None, width=100)
    try:
        write_atomic(path, text)      # a node's state folder: read by a restarted node
    except OSError as e:
        raise MirrorsFileError(f"{path}: cannot write ({e.strerror})") from None


def load_mirrors(path) -> tuple[Mirror, ...]:
    """The planes of a mirrors.yaml, in :data:`VIEWS` order."""
    data = read_facecap_file(path, "mirrors file", "facecap_mirrors", FORMAT_VERSION,
                             error=MirrorsFileError, setting="reconstruction.mirrors_file",
                             writer="facecap reconstruct")
    where = str(path)
    planes = data.get("mirrors")
    if not isinstance(planes, dict) or not planes:
        raise MirrorsFileError(f"{where}: mirrors: expected a mapping of view name to plane")
    out = []
    for view, p in planes.items():
        key = f"{where}: mirrors.{view}"
        if view not in VIEWS[1:]:
            raise MirrorsFileError(f"{key}: not a mirror view (one of {', '.join(VIEWS[1:])})")
        if not isinstance(p, dict) or "u" not in p or "d_mm" not in p:
            raise MirrorsFileError(f"{key}: expected u: [a, b, c] and d_mm")
        try:
            u = np.asarray(p["u"], float).reshape(3)
            d = float(p["d_mm"]) / 1000.0
            res = p.get("residual_px")
            res = float("nan") if res is None else float(res)
        except (TypeError, ValueError):
            raise MirrorsFileError(f"{key}: u must be 3 numbers and d_mm a number") from None
        if not (np.isfinite(u).all() and np.isfinite(d)) or \
                abs(np.linalg.norm(u) - 1.0) > UNIT_TOLERANCE:
            raise MirrorsFileError(f"{key}.u: expected a unit normal, got {p['u']!r}")
        if u[2] > 0:
            u, d = -u, -d
        out.append(Mirror(view, u / np.linalg.norm(u), d, res))
    return tuple(sorted(out, key=lambda m: VIEWS.index(m.view)))
