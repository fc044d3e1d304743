"""Reading the YAML files a user writes (session, camera_info), with one-line errors."""
from __future__ import annotations

from pathlib import Path

import yaml

from .errors import SessionError


def read_yaml(path, what: str):
    """The parsed content of ``path``; :class:`SessionError` naming the file, ``what`` it is
    (e.g. ``"session file"``) and the problem, with the line of a syntax error."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SessionError(f"{path}: {what} not found") from None
    except UnicodeDecodeError:
        raise SessionError(f"{path}: {what} is not a text (UTF-8) file") from None
    except IsADirectoryError:
        raise SessionError(f"{path}: {what} is a directory, not a file") from None
    except OSError as e:
        raise SessionError(f"{path}: cannot read {what} ({e.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        where = f"line {mark.line + 1}: {problem}" if mark is not None else problem
        raise SessionError(f"{path}: not valid YAML ({where})") from None
