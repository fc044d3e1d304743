"""The reconstructor's hand-over folder (the node's ``state_dir``): what a reconstructor
restarted mid-take needs from the one that died, so that it goes on where that one stopped
instead of starting the take again.

A reconstructor started mid-take would otherwise estimate the mirror planes afresh (its first
output after ``first_plane_frames`` frames, on fewer frames than the first one had) and wait for
a new neutral frame, a frame with three rigid markers in 3D: with the paper's ears, which the
front view sees edge-on, often only the first frames of a take have one, so it would publish
nothing (docs/geometry.md, "A restarted reconstructor"). And a new neutral frame would be
another neutral face: the facial motion downstream would jump.

The folder holds the planes (``mirrors.yaml``, :mod:`.mirrors_file`) and the head frame with the
last pose (``head_frame.yaml``, :mod:`.head_frame_file`), each written atomically when it changes
(the head frame at most every ``period_s``, since its last pose changes every frame). A
reconstructor started with the folder takes both over as a previous run's ``mirrors_file`` and
``head_frame_file``: planes fixed, the head frame kept. ``facecap launch`` gives its
reconstructor (and the warm spare) a fresh folder in its run folder.
"""
from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

from facecap_common.errors import FacecapError
from facecap_common.session import ReconstructionConfig, Session

from .head_frame_file import load_head_frame, save_head_frame
from .mirrors_file import load_mirrors, save_mirrors

MIRRORS = "mirrors.yaml"
HEAD_FRAME = "head_frame.yaml"


class Handover:
    """The folder ``path``; :meth:`resume` reads it, :meth:`save` writes it."""

    def __init__(self, path, session: Session, period_s: float = 1.0):
        self.path = Path(path).expanduser()
        self.session = session
        self.period_s = period_s
        self._mirrors_saved = None
        self._head_saved_at = -float("inf")
        self._neutral_saved = None

    def resume(self, config: ReconstructionConfig) -> tuple[ReconstructionConfig, list[str]]:
        """``config`` with what the folder holds as its ``mirrors_file`` / ``head_frame_file``
        (a file the session already names wins), and what was taken over, for the log. A file
        that cannot be read is skipped and named in the list (the take goes on without it)."""
        self._create()
        notes = []
        mirrors, head = self.path / MIRRORS, self.path / HEAD_FRAME
        if mirrors.exists() and not config.mirrors_file:
            try:
                load_mirrors(mirrors)
                config = replace(config, mirrors_file=str(mirrors))
                notes.append("the mirror planes")
            except FacecapError as e:
                notes.append(f"not the planes: {e}")
        if head.exists() and not config.head_frame_file:
            try:
                load_head_frame(head, self.session)
                config = replace(config, head_frame_file=str(head))
                notes.append("the head frame")
            except FacecapError as e:
                notes.append(f"not the head frame: {e}")
        return config, notes

    def save(self, rec, now: float | None = None) -> None:
        """Write what changed in ``rec`` (a :class:`~.reconstructor.Reconstructor`): new planes
        at once, the head frame when its neutral frame changed (a new plane estimate re-bases
        it) or every ``period_s``. Raises :class:`FacecapError` when a file cannot be written."""
        now = time.monotonic() if now is None else now
        if rec.planes is not None and rec.mirrors and rec.mirrors is not self._mirrors_saved:
            self._create()
            save_mirrors(self.path / MIRRORS, rec.mirrors, rec.report.method, rec.report.frames)
            self._mirrors_saved = rec.mirrors
        if not rec.head.referenced:
            return
        changed = self._neutral_saved is None or rec.head.neutral is not self._neutral_saved
        if changed or now - self._head_saved_at >= self.period_s:     # a copy, only then
            self._create()
            save_head_frame(self.path / HEAD_FRAME, rec.head.head_frame(), self.session)
            self._head_saved_at, self._neutral_saved = now, rec.head.neutral

    def _create(self) -> None:
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise FacecapError(f"{self.path}: cannot create the state folder ({e.strerror})") \
                from None
