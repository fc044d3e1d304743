"""Output files: nothing the user owns is overwritten unless they ask for it.

Every verb and node that writes files checks its outputs here before writing anything::

    check_output(args.output, force=args.force, what="bag")            # one file
    prepare_output_dir(args.out, ["session.yaml", "capture.mkv"], force=args.force)

Both raise :class:`OutputExistsError` (a :class:`~facecap_common.errors.FacecapError`) with one
line naming the path and the way out (``--force`` for a verb, ``overwrite:=true`` for a node: pass
``flag``), and check that the folder is writable, so that a run fails before it has done any work.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

from .errors import FacecapError

#: How a verb's user asks to replace outputs (a node passes ``flag="-p overwrite:=true"``).
FORCE_FLAG = "--force"


class OutputExistsError(FacecapError):
    """An output exists (and no ``--force``), or cannot be written at all."""


def check_output(path, force: bool, what: str = "output", *, flag: str = FORCE_FLAG) -> Path:
    """``path`` as a :class:`Path` if it may be written: it does not exist (or ``force``), it is
    not a folder, and its folder exists and is writable. Creates nothing."""
    path = Path(path).expanduser()
    if path.is_dir():
        raise OutputExistsError(f"{path}: {what} is a folder (give a file name)")
    if path.exists() or path.is_symlink():
        if not force:
            raise OutputExistsError(f"{path}: {what} exists; not overwriting it (use {flag} "
                                    f"to replace it, or choose another name)")
        if not os.access(path, os.W_OK):
            raise OutputExistsError(f"cannot write {what} '{path}': it exists and is not "
                                    f"writable")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise OutputExistsError(f"cannot write {what} '{path}': folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputExistsError(f"cannot write {what} '{path}': folder {parent} is not "
                                f"writable")
    return path


def prepare_output_dir(folder, names: Iterable[str], force: bool, *,
                       flag: str = FORCE_FLAG) -> Path:
    """Create ``folder`` if needed and check that none of ``names`` (files inside it) exists,
    unless ``force``; the error names every existing one. Returns the folder."""
    folder = Path(folder).expanduser()
    if folder.exists() and not folder.is_dir():
        raise OutputExistsError(f"{folder}: not a folder")
    existing = [n for n in names if (folder / n).exists() or (folder / n).is_symlink()]
    if existing and not force:
        shown = ", ".join(existing[:5]) + (f" and {len(existing) - 5} more"
                                           if len(existing) > 5 else "")
        raise OutputExistsError(f"{folder}: would overwrite {shown}; not overwriting (use "
                                f"{flag} to replace, or choose another folder)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputExistsError(f"{folder}: cannot create the folder ({e.strerror})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputExistsError(f"{folder}: folder is not writable")
    return folder


def write_atomic(path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename: a
    reader (another process starting meanwhile, or the next run after a crash) sees the old
    file or the new one, never part of one. Raises OSError (the temporary file removed)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        else:
            tmp.write_text(data)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
