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
"""
from __future__ import annotations

import os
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
    :class:`~facecap_common.errors.FacecapError` when ``FACECAP_DDS_PROFILE`` names a missing file.
    """
    env = os.environ if environ is None else environ
    for var in PROFILE_ENV_VARS:
        if env.get(var):
            return Path(env[var])
    choice = env.get(ENV_CHOICE, "").strip()
    if choice.lower() == "default":
        return None
    if choice:
        path = Path(choice).expanduser().resolve()
        if not path.is_file():
            raise FacecapError(f"{ENV_CHOICE}={choice}: no such Fast DDS profile file "
                               f"(use 'default' for Fast DDS defaults)")
    else:
        path = shipped_profile()
    for var in PROFILE_ENV_VARS:
        env[var] = str(path)
    return path
