"""The Fast DDS transport profile every facecap process runs with (see docs/transport.md).

Fast DDS reads its XML profiles once, when the first participant is created, from the file named
by ``FASTRTPS_DEFAULT_PROFILES_FILE`` (Fast DDS 2.x, what the Jazzy wheels ship) or
``FASTDDS_DEFAULT_PROFILES_FILE`` (Fast DDS 3.x). :func:`ensure_dds_profile` must therefore run
before ``rclpy.init``; :func:`facecap_common.node.run_node` calls it.

``FACECAP_DDS_PROFILE`` chooses:

* unset (or empty): the shipped ``dds/facecap_fastdds.xml`` (large shared-memory segments + UDPv4);
* ``default``: no profile at all, Fast DDS's built-in transports;
* a path: that XML file.

A profile file the user already named in ``FASTRTPS_DEFAULT_PROFILES_FILE`` /
``FASTDDS_DEFAULT_PROFILES_FILE`` always wins over all three.

Whichever file is chosen must exist and be well-formed XML: Fast DDS silently falls back to its
built-in transports when it cannot parse a profile, so :func:`ensure_dds_profile` refuses such a
file with a one-line :class:`~facecap_common.errors.FacecapError` instead.
"""
from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from importlib.resources import files
from pathlib import Path

from .errors import FacecapError

ENV_CHOICE = "FACECAP_DDS_PROFILE"
PROFILE_ENV_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def shipped_profile() -> Path:
    """Path of the XML profile shipped as package data."""
    return Path(str(files("facecap_common") / "dds" / "facecap_fastdds.xml"))


def ensure_dds_profile(environ=None) -> Path | None:
    """Point Fast DDS at facecap's transport profile unless the user chose one.

    Returns the profile file in effect (``None``: Fast DDS defaults). Raises
    :class:`~facecap_common.errors.FacecapError` when the chosen file is missing or is not
    well-formed XML.
    """
    env = os.environ if environ is None else environ
    for var in PROFILE_ENV_VARS:
        if env.get(var):
            path = Path(env[var]).expanduser()
            _check_profile(path, f"{var}={env[var]}")
            return path
    choice = env.get(ENV_CHOICE, "").strip()
    if choice.lower() == "default":
        return None
    if choice:
        path = Path(choice).expanduser().resolve()
        _check_profile(path, f"{ENV_CHOICE}={choice}")
    else:
        path = shipped_profile()
        _check_profile(path, "shipped profile")
    for var in PROFILE_ENV_VARS:
        env[var] = str(path)
    return path


def _check_profile(path: Path, where: str) -> None:
    """:class:`FacecapError` unless ``path`` is a readable, well-formed XML file."""
    if not path.is_file():
        raise FacecapError(f"{where}: no such Fast DDS profile file "
                           f"(use {ENV_CHOICE}=default for Fast DDS defaults)")
    try:
        ET.parse(path)
    except ET.ParseError as e:
        raise FacecapError(f"{where}: {path} is not a valid Fast DDS XML profile ({e})") from None
    except OSError as e:
        raise FacecapError(f"{where}: cannot read {path} ({e.strerror})") from None
