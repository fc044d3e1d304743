"""User corrections of a tracked take: the file ``facecap label --review`` writes and
``facecap process --corrections FILE`` applies (paper section 3.2, the user re-placing a marker
the tracker lost or swapped, as the initial clicks of step 1).

The file (YAML, read through :func:`facecap_common.yamlfile.read_yaml`)::

    facecap_corrections: 1
    corrections:
      - {frame: 12, marker: brow_l_2, view: front, uv: [312.4, 201.9]}
      - {frame: 40, marker: lip_u_1, view: mirror_left, occluded: true}

- ``frame``: the ``frame`` column of ``markers_2d.csv`` (0 = the first processed frame; a run
  with ``--start-frame`` counts from there);
- ``marker``: a marker name of the session; ``view``: front, mirror_left or mirror_right;
- ``uv``: raw image pixels (x, y) near the marker's dot in that frame: the tracker restarts the
  track there, snapped to the dot centre (:func:`facecap_tracker.tracker.snap`, within
  ``tracker.snap_px``), its template re-taken, and tracks it on from that frame;
- ``occluded: true`` instead of ``uv``: the marker is LOST in that view from that frame on and is
  not searched until a later correction places it again.

A marker has at most one correction per frame and view. A correction at frame 0 replaces the
session's first-frame position (:func:`session_with_first_frame`), later ones go through
:meth:`MarkerTracker.reinitialise` just before their frame (:class:`CorrectionSchedule`).
Every problem is refused with one line naming the file, the entry and what to do.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from facecap_common.errors import FacecapError
from facecap_common.session import VIEWS, Session
from facecap_common.yamlfile import read_yaml, short_repr

#: The ``facecap_corrections`` version this module reads and writes.
FORMAT_VERSION = 1
#: Keys an entry may have (``uv`` or ``occluded``, not both).
ENTRY_KEYS = ("frame", "marker", "view", "uv", "occluded")


class CorrectionsError(FacecapError):
    """A corrections file (or a page's corrections) is missing or malformed."""


@dataclass(frozen=True)
class Corrections:
    """K corrections as arrays, sorted by (frame, view, marker).

    ``frame`` (K,) int, ``marker`` (K,) int (session order), ``view`` (K,) int (:data:`VIEWS`
    order), ``uv`` (K, 2) raw pixels, NaN rows where the marker is occluded.
    """

    frame: np.ndarray
    marker: np.ndarray
    view: np.ndarray
    uv: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def occluded(self) -> np.ndarray:
        """(K,) True where the correction marks the marker occluded."""
        return ~np.isfinite(self.uv).all(axis=1)

    @classmethod
    def empty(cls) -> "Corrections":
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                   np.zeros((0, 2)))

    def select(self, keep: np.ndarray) -> "Corrections":
        return Corrections(self.frame[keep], self.marker[keep], self.view[keep], self.uv[keep])


def parse_corrections(data, session: Session, where: str = "corrections",
                      n_frames: int | None = None) -> Corrections:
    """Validate the parsed YAML/JSON ``data`` (the mapping of the file) against ``session``;
    ``n_frames`` (if known) bounds the frame numbers. :class:`CorrectionsError`
    ``"<where>: corrections[i].key: problem"`` on the first problem."""
    if not isinstance(data, dict) or data.get("facecap_corrections") != FORMAT_VERSION:
        raise CorrectionsError(f"{where}: facecap_corrections: expected {FORMAT_VERSION} (a "
                               f"file written by facecap label --review)")
    unknown = sorted(set(data) - {"facecap_corrections", "corrections"}, key=str)
    if unknown:
        raise CorrectionsError(f"{where}: {short_repr(unknown[0])}: unknown key (expected "
                               f"facecap_corrections, corrections)")
    entries = data.get("corrections")
    if entries is None:
        entries = []
    if not isinstance(entries, list):
        raise CorrectionsError(f"{where}: corrections: expected a list of {{frame, marker, "
                               f"view, uv | occluded}}, got {type(entries).__name__}")
    names = {n: i for i, n in enumerate(session.marker_names)}
    width, height = session.camera.width, session.camera.height
    k = len(entries)
    frame = np.zeros(k, np.int64)
    marker = np.zeros(k, np.int64)
    view = np.zeros(k, np.int64)
    uv = np.full((k, 2), np.nan)
    seen: dict[tuple, int] = {}
    for i, e in enumerate(entries):
        key = f"{where}: corrections[{i}]"
        if not isinstance(e, dict):
            raise CorrectionsError(f"{key}: expected a mapping {{frame, marker, view, uv}}, "
                                   f"got {short_repr(e)}")
        extra = [x for x in e if x not in ENTRY_KEYS]
        if extra:
            raise CorrectionsError(f"{key}: {short_repr(extra[0])}: unknown key (expected "
                                   f"{', '.join(ENTRY_KEYS)})")
        f = e.get("frame")
        if isinstance(f, bool) or not isinstance(f, int) or f < 0:
            raise CorrectionsError(f"{key}.frame: expected a frame number >= 0, got "
                                   f"{short_repr(f)}")
        if n_frames is not None and f >= n_frames:
            raise CorrectionsError(f"{key}.frame: {f} is beyond the take (frames 0.."
                                   f"{n_frames - 1})")
        m = e.get("marker")
        if m not in names:
            hint = _did_you_mean(m, names)
            raise CorrectionsError(f"{key}.marker: {short_repr(m)} is not a marker of the "
                                   f"session{hint}")
        v = e.get("view")
        if v not in VIEWS:
            raise CorrectionsError(f"{key}.view: {short_repr(v)} is not one of "
                                   f"{', '.join(VIEWS)}")
        occ = e.get("occluded", False)
        if not isinstance(occ, bool):
            raise CorrectionsError(f"{key}.occluded: expected true or false, got "
                                   f"{short_repr(occ)}")
        if occ == ("uv" in e):
            raise CorrectionsError(f"{key}: give either uv: [x, y] or occluded: true")
        if not occ:
            p = e["uv"]
            if not isinstance(p, (list, tuple)) or len(p) != 2 or not all(
                    isinstance(c, (int, float)) and not isinstance(c, bool)
                    and math.isfinite(c) for c in p):
                raise CorrectionsError(f"{key}.uv: expected [x, y] pixels, got "
                                       f"{short_repr(p)}")
            if not (0 <= p[0] <= width - 1 and 0 <= p[1] <= height - 1):
                raise CorrectionsError(f"{key}.uv: {short_repr(list(p))} is outside the "
                                       f"{width}x{height} image")
            uv[i] = p
        ident = (f, v, m)
        if ident in seen:
            raise CorrectionsError(f"{key}: marker {m} in view {v} at frame {f} is corrected "
                                   f"twice (also corrections[{seen[ident]}]): keep one")
        seen[ident] = i
        frame[i], marker[i], view[i] = f, names[m], VIEWS.index(v)
    order = np.lexsort((marker, view, frame))
    return Corrections(frame[order], marker[order], view[order], uv[order])


def load_corrections(path, session: Session, n_frames: int | None = None) -> Corrections:
    """The corrections of the file ``path`` for ``session`` (:func:`parse_corrections`)."""
    try:
        data = read_yaml(path, "corrections file")
    except FacecapError as e:
        raise CorrectionsError(str(e)) from None
    return parse_corrections(data, session, str(path), n_frames)


def corrections_dict(corrections: Corrections, session: Session) -> dict:
    """The mapping of the file (JSON- and YAML-ready), entries sorted by frame."""
    names = session.marker_names
    entries = []
    for f, m, v, p in zip(corrections.frame.tolist(), corrections.marker.tolist(),
                          corrections.view.tolist(), corrections.uv.tolist()):
        e = {"frame": f, "marker": names[m], "view": VIEWS[v]}
        if math.isfinite(p[0]):
            e["uv"] = [round(p[0], 3), round(p[1], 3)]
        else:
            e["occluded"] = True
        entries.append(e)
    return {"facecap_corrections": FORMAT_VERSION, "corrections": entries}


def corrections_text(corrections: Corrections, session: Session) -> str:
    """The file's text: a comment line, then one flow mapping per entry."""
    d = corrections_dict(corrections, session)
    lines = ["# facecap corrections: facecap process INPUT --corrections THIS_FILE",
             f"facecap_corrections: {FORMAT_VERSION}"]
    if not d["corrections"]:
        return "\n".join(lines + ["corrections: []"]) + "\n"
    lines.append("corrections:")
    for e in d["corrections"]:
        lines.append("  - " + yaml.safe_dump(e, default_flow_style=True, sort_keys=False,
                                             width=200).strip())
    return "\n".join(lines) + "\n"


def save_corrections(path, corrections: Corrections, session: Session) -> None:
    path = Path(path)
    try:
        path.write_text(corrections_text(corrections, session))
    except OSError as e:
        raise CorrectionsError(f"{path}: cannot write ({e.strerror})") from None


def session_with_first_frame(session: Session, corrections: Corrections) -> Session:
    """``session`` with the first-frame positions (``markers[].initial``) replaced by the
    corrections at frame 0 (occluded: the view removed), so the tracker starts from them."""
    first = corrections.select(corrections.frame == 0)
    if not len(first):
        return session
    markers = list(session.markers)
    for m, v, p in zip(first.marker.tolist(), first.view.tolist(), first.uv.tolist()):
        initial = dict(markers[m].initial)
        if math.isfinite(p[0]):
            initial[VIEWS[v]] = (p[0], p[1])
        else:
            initial.pop(VIEWS[v], None)
        markers[m] = dataclasses.replace(markers[m], initial=initial)
    return dataclasses.replace(session, markers=tuple(markers))


class CorrectionSchedule:
    """The corrections after frame 0, grouped by frame: :meth:`apply` before the tracker's
    update of frame ``f`` hands that frame's corrections to
    :meth:`~facecap_tracker.tracker.MarkerTracker.reinitialise` (applied from that update:
    snapped in that frame's image, tracked on from it)."""

    def __init__(self, corrections: Corrections):
        later = corrections.select(corrections.frame > 0)
        frames, start = np.unique(later.frame, return_index=True)
        bounds = np.append(start, len(later))
        #: frame -> slice of ``later`` (sorted by frame)
        self._by_frame = {int(f): slice(int(a), int(b))
                          for f, a, b in zip(frames, bounds[:-1], bounds[1:])}
        self._later = later
        self.applied = 0

    def apply(self, tracker, frame: int) -> int:
        """Queue frame ``frame``'s corrections on ``tracker``; returns how many."""
        s = self._by_frame.get(int(frame))
        if s is None:
            return 0
        c = self._later
        for m, v, p in zip(c.marker[s].tolist(), c.view[s].tolist(), c.uv[s]):
            tracker.reinitialise(m, v, p)
        self.applied += s.stop - s.start
        return s.stop - s.start


def _did_you_mean(name, names) -> str:
    import difflib

    if not isinstance(name, str):
        return ""
    close = difflib.get_close_matches(name, list(names), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
