"""``facecap bag check FILE`` / ``facecap bag recover BROKEN.mcap -o FIXED.mcap``.

``check`` exits 0 for a complete bag (and prints its messages per topic), 1 for a truncated or
damaged one (saying how many messages ``recover`` can save). ``recover`` rewrites every message
of the complete chunks of a bag whose writer was killed into a valid bag
(:mod:`facecap_common.bag.recover`).
"""
from __future__ import annotations


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "bag", help="check a bag, or recover the complete chunks of a truncated one",
        description="Check an MCAP bag, or recover a bag whose recorder was killed (no summary or "
                    "footer) by rewriting every message of its complete chunks into a new bag.")
    sub = p.add_subparsers(dest="bag_command", metavar="COMMAND", required=True)
    c = sub.add_parser("check", help="is the bag complete? (exit 0: yes, 1: no)",
                       description="Open the bag as every reader does; exit 0 if it is complete, "
                                   "1 if not (saying how many messages can be recovered).")
    c.add_argument("bag", metavar="FILE", help="the .mcap file")
    c.set_defaults(func=run_check)
    r = sub.add_parser("recover", help="rewrite the complete chunks of a truncated bag",
                       description="Rewrite every message of the complete chunks of BROKEN "
                                   "(schemas, channels, QoS, metadata and attachments kept) into "
                                   "a valid bag with a summary.")
    r.add_argument("bag", metavar="BROKEN.mcap", help="the truncated bag")
    r.add_argument("-o", "--output", required=True, metavar="FIXED.mcap",
                   help="the bag to write (must not exist unless --force)")
    r.add_argument("--force", action="store_true", help="replace an existing output")
    r.set_defaults(func=run_recover)


def run_check(args) -> int:
    from facecap_common.bag.recover import check

    ok, line = check(args.bag)
    print(f"facecap bag check: {line}")
    return 0 if ok else 1


def run_recover(args) -> int:
    from facecap_common.bag.recover import recover

    r = recover(args.bag, args.output, force=args.force)
    span = (r.end_ns - r.start_ns) / 1e9 if r.messages else 0.0
    state = ("complete" if r.complete else r.stopped_at if r.stopped_at else
             "no summary; it ends after its last complete chunk")
    topics = ", ".join(f"{t} {n}" for t, n in r.per_topic.items())
    print(f"facecap bag recover: {r.messages} messages ({span:.2f} s; {topics}) from "
          f"{args.bag} ({state}) to {args.output}")
    return 0
