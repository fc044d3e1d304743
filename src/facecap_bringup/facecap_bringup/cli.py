"""The ``facecap`` command: one verb per job (see the README's command table).

Each verb lives in its own module exposing ``add_parser(subparsers)``; the parser it registers sets
``func(args) -> int``. Errors a user can fix are :class:`FacecapError` and print as one line.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from facecap_common.errors import FacecapError

# verb module (facecap_bringup.<name>) for each verb, in help order
VERB_MODULES = ("sim", "demo", "launch", "process", "check_session", "detect", "calibrate",
                "reconstruct", "fit_model", "export", "view", "label", "record", "play", "bag")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every verb, or with ``only`` (a verb module name) of that verb alone:
    the verb modules import numpy, OpenCV, scipy, rclpy... at the top, ~3 s together, while a
    single verb needs only its own (``facecap process`` starts ~1.5 s sooner)."""
    parser = argparse.ArgumentParser(
        prog="facecap",
        description="3D facial motion capture from one camera and two mirrors (ROS 2 Jazzy).")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", required=True)
    for name in (only,) if only else VERB_MODULES:
        try:
            module = importlib.import_module(f"facecap_bringup.verbs.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"facecap_bringup.verbs.{name}":
                raise
            continue  # verb not built yet
        module.add_parser(sub)
    return parser


def _verb_module(argv: list[str]) -> str | None:
    """The module of the verb ``argv`` starts with, if it names one (``fit-model`` ->
    ``fit_model``); None for ``--help``, a typo or nothing (the full parser answers those)."""
    name = argv[0].replace("-", "_") if argv else ""
    return name if name in VERB_MODULES else None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_verb_module(argv))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except FacecapError as e:
        print(f"facecap {args.verb}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
