"""Message type names and complete ``ros2msg`` definitions, built the way rosbag2 builds them.

rosbag2 (``rosbag2_cpp/message_definitions/local_message_definition_source.cpp``) stores the root
``.msg`` file verbatim (comments, constants and the final newline included), then for every
dependency, depth first, each type once, in sorted order per file::

    "\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + <that .msg file verbatim>

Dependencies are the field types found by rosbag2's own regular expression; a type without a
package (``Header`` inside std_msgs) belongs to the package of the file that names it.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import lru_cache
from pathlib import Path

from ..errors import BagError

DELIMITER = "=" * 80
# Same expression as rosbag2's MSG_FIELD_TYPE_REGEX: the first word of a line, before any [..].
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``'sensor_msgs/msg/Image'`` (or ``'sensor_msgs/Image'``) -> its three parts."""
    m = _TYPE.match(type_name)
    if m is None:
        raise BagError(f"'{type_name}' is not a ROS message type name (expected pkg/msg/Type)")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type_name(type_name: str) -> str:
    """The rosbag2 spelling ``pkg/msg/Type`` of a type name."""
    return "/".join(split_type_name(type_name))


def type_name_of(msg_or_class) -> str:
    """``pkg/msg/Type`` of an rclpy message instance or class."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or not hasattr(cls, "_TYPE_SUPPORT"):
        raise BagError(f"{cls.__module__}.{cls.__name__} is not an rclpy message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def share_dirs() -> list[Path]:
    """Where ``<pkg>/msg/<Type>.msg`` files are looked for: ``sys.prefix/share``, then every
    ``AMENT_PREFIX_PATH`` entry's ``share``."""
    roots = [Path(sys.prefix) / "share"]
    roots += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
              if p]
    seen, out = set(), []
    for r in roots:
        if r not in seen:
            seen.add(r)
            out.append(r)
    return out


def _find(pkg: str, ns: str, name: str, ext: str) -> Path | None:
    for root in share_dirs():
        path = root / pkg / ns / f"{name}{ext}"
        if path.is_file():
            return path
    return None


@lru_cache(maxsize=None)
def _msg_text(pkg: str, ns: str, name: str) -> str:
    path = _find(pkg, ns, name, ".msg")
    if path is None:
        where = ", ".join(str(r) for r in share_dirs())
        raise BagError(f"no definition {pkg}/{ns}/{name}.msg under {where}: install the message "
                       f"package or add its prefix to AMENT_PREFIX_PATH")
    return path.read_text(encoding="utf-8")


def _dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The complete ``ros2msg`` text of ``type_name`` (``pkg/msg/Type``), as rosbag2 writes it."""
    seen: set[tuple[str, str, str]] = set()

    def append(key: tuple[str, str, str], depth: int) -> str:
        if depth <= 0:
            raise BagError(f"message definition of {type_name} nests too deeply (cycle?)")
        text = _msg_text(*key)
        out = text
        for dep in _dependencies(text, key[0]):
            dep_key = split_type_name(dep)
            if dep_key not in seen:
                seen.add(dep_key)
                out += f"\n{DELIMITER}\nMSG: {dep}\n" + append(dep_key, depth - 1)
        return out

    return append(split_type_name(type_name), 50)


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type description hash from the installed ``<Type>.json``, or ``''``."""
    pkg, ns, name = split_type_name(type_name)
    path = _find(pkg, ns, name, ".json")
    if path is None:
        return ""
    try:
        hashes = json.loads(path.read_text(encoding="utf-8")).get("type_hashes", [])
    except (OSError, ValueError):
        return ""
    full = f"{pkg}/{ns}/{name}"
    return next((h.get("hash_string", "") for h in hashes if h.get("type_name") == full), "")
