"""Refusals: every refused input counted, one log line per cause."""
from facecap_common.refusals import Refusals


def test_counts_every_refusal_and_logs_each_cause_once():
    lines = []
    r = Refusals(lines.append)
    for cause in ("size", "size", "encoding", "size"):
        r.refuse(cause, f"refused: {cause}")
    assert r.count == 4
    assert lines == ["refused: size", "refused: encoding"]
