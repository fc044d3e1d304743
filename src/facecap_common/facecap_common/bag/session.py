"""The session a bag carries: a ``session.yaml`` MCAP attachment, so a bag runs with no other file.

A bag written by ``facecap sim`` (and any bag a user attaches a session to) holds its session file
as an Attachment record named :data:`SESSION_ATTACHMENT` (media type :data:`SESSION_MEDIA_TYPE`).
That session is self-contained: the camera is inline (no ``camera_info`` file) and it names no
source (the bag itself is the source). ``facecap process`` and the ``frame_source`` node use it
when they are given a bag and no session.

    with BagWriter("take.mcap") as bag:
        attach_session(bag, session.to_dict())
    session = session_from_bag("take.mcap")     # a Session (source.uri = the bag) or None
"""
from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import yaml

from ..errors import SessionError
from ..session import Session, parse_session
from .reader import BagReader
from .writer import BagWriter

SESSION_ATTACHMENT = "session.yaml"
SESSION_MEDIA_TYPE = "application/yaml"


def session_yaml(session: dict, header: str = "") -> str:
    """The YAML text of a session mapping (block style, keys in their given order), with an
    optional ``# ...`` comment ``header`` (lines ending in newlines)."""
    return header + yaml.safe_dump(session, sort_keys=False, default_flow_style=None, width=100)


def self_contained(session: dict) -> dict:
    """A copy of the session mapping that references no other file: its source's ``uri`` is
    dropped (the bag is the source). Raises :class:`SessionError` if the camera is given as a
    ``camera_info`` file rather than inline (use :meth:`Session.to_dict`)."""
    camera = session.get("camera") or {}
    if "camera_info" in camera:
        raise SessionError(f"session attachment: camera.camera_info: a bag's session must give "
                           f"the camera inline, not the file {camera['camera_info']!r} "
                           f"(use Session.to_dict())")
    out = dict(session)
    out["source"] = {k: v for k, v in (session.get("source") or {}).items() if k != "uri"}
    return out


def attach_session(bag: BagWriter, session: dict, log_time_ns: int = 0) -> None:
    """Store the session mapping in ``bag`` as the ``session.yaml`` attachment, after checking
    that it is a valid, self-contained session (:func:`self_contained`, :func:`parse_session`)."""
    data = self_contained(session)
    parse_session(data)
    bag.add_attachment(SESSION_ATTACHMENT, session_yaml(data).encode("utf-8"),
                       SESSION_MEDIA_TYPE, log_time_ns)


def session_from_bag(path: str | os.PathLike) -> Session | None:
    """The session carried by the bag at ``path`` (its ``source.uri`` set to the bag), or
    ``None`` when it carries none. A bag that cannot be read raises
    :class:`~facecap_common.errors.BagError`, a carried session that is not valid
    :class:`SessionError`, each with one line naming the bag."""
    path = Path(path)
    found = BagReader(path).attachments(SESSION_ATTACHMENT)
    if not found:
        return None
    where = f"{path}: attachment {SESSION_ATTACHMENT}"
    try:
        data = yaml.safe_load(found[-1].data.decode("utf-8"))
    except UnicodeDecodeError:
        raise SessionError(f"{where}: not UTF-8 text") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise SessionError(f"{where}: not valid YAML ("
                           + (f"line {mark.line + 1}: " if mark is not None else "")
                           + f"{problem})") from None
    if isinstance(data, dict) and "camera_info" in (data.get("camera") or {}):
        raise SessionError(f"{where}: camera.camera_info: refers to a file outside the bag "
                           f"(the carried session must give the camera inline)")
    try:
        session = parse_session(data)
    except SessionError as e:
        problem = str(e).split(": ", 1)[-1]   # parse_session names the file 'session'
        raise SessionError(f"{where}: {problem}") from None
    return replace(session, source=replace(session.source, uri=str(path)))
