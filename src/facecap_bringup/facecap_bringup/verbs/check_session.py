"""``facecap check-session FILE``: validate a session file and summarise it."""
from __future__ import annotations

import numpy as np

from facecap_common.session import VIEWS, load_session


def add_parser(sub) -> None:
    p = sub.add_parser("check-session", help="validate a session file",
                       description="Load and validate a session file; print a summary or one "
                                   "line naming the key at fault.")
    p.add_argument("session", help="session YAML")
    p.set_defaults(func=run)


def run(args) -> int:
    s = load_session(args.session)
    init = s.initial_positions()
    seen = ", ".join(f"{v} {int(np.isfinite(init[i, :, 0]).sum())}"
                     for i, v in enumerate(VIEWS) if v in s.views)
    print(f"{s.path}: ok: '{s.name}', {s.camera.width}x{s.camera.height} camera, "
          f"{len(s.markers)} markers (placed in frame 0: {seen}), "
          f"{len(s.rigid_markers)} rigid head markers, {len(s.rulers)} ruler(s)")
    return 0
