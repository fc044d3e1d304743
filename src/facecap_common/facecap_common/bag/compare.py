"""Do two bags hold the same messages? (``python -m facecap_common.bag.compare A B``)

Serialised CDR is not a fingerprint of content: Fast CDR leaves its alignment padding bytes
uninitialised, so re-serialising the same message can give different bytes. Two bags are the
same when their topics, types, QoS metadata, attachments, times and *deserialised* messages are
equal. Used by ``make sample`` so that ``bags/sample.mcap`` is only rewritten when its content
changes.
"""
from __future__ import annotations

import sys
from itertools import zip_longest
from pathlib import Path

from ..errors import BagError
from .reader import BagReader


def first_difference(a: str | Path, b: str | Path) -> str | None:
    """``None`` if the bags hold the same content, else one line saying where they differ."""
    ra, rb = BagReader(a), BagReader(b)
    if ra.topics() != rb.topics():
        return f"topics differ: {sorted(ra.topics().items())} vs {sorted(rb.topics().items())}"
    for topic in ra.topics():
        if ra.qos_profiles(topic) != rb.qos_profiles(topic):
            return f"{topic}: offered QoS differs"
    if ra.attachments() != rb.attachments():
        return (f"attachments differ: {[a.name for a in ra.attachments()]} vs "
                f"{[a.name for a in rb.attachments()]} (or their content)")
    for i, (ma, mb) in enumerate(zip_longest(ra.messages(), rb.messages())):
        if ma is None or mb is None:
            return f"message {i}: one bag ends here"
        if ma[0] != mb[0] or ma[2:] != mb[2:]:
            return f"message {i}: topic or times differ ({ma[0]} @ {ma[2]} vs {mb[0]} @ {mb[2]})"
        if ma[1] != mb[1]:
            return f"message {i} on {ma[0]} @ {ma[2]}: content differs"
    return None


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m facecap_common.bag.compare A.mcap B.mcap", file=sys.stderr)
        return 2
    try:
        diff = first_difference(*args)
    except BagError as e:
        print(f"compare: error: {e}", file=sys.stderr)
        return 2
    print(f"{args[0]} and {args[1]}: " + ("same content" if diff is None else diff))
    return 0 if diff is None else 1


if __name__ == "__main__":
    sys.exit(main())
