"""``facecap play BAG [--rate R] [--loop] [--topics ...]``: the ``player`` node, in this process."""
from __future__ import annotations


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "play", help="replay an .mcap bag onto its recorded topics",
        description="Replay an MCAP bag onto its recorded topics with their recorded types and "
                    "QoS, at the recorded rate.")
    p.add_argument("bag", metavar="BAG", help="the .mcap file")
    p.add_argument("--rate", type=float, default=1.0,
                   help="speed factor: 1 real time (default), 2 twice as fast, 0 flat out")
    p.add_argument("--loop", action="store_true", help="start again at the end (Ctrl-C to stop)")
    p.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="SECONDS",
                   help="start this many seconds into the bag")
    p.add_argument("--wait-for-subscribers", type=int, default=1, metavar="N",
                   help="wait until every topic has N subscribers before starting (default 1; "
                        "0: start at once)")
    p.add_argument("--wait-timeout", type=float, default=10.0, metavar="SECONDS",
                   help="replay anyway after this long without subscribers (default 10)")
    p.set_defaults(func=run)


def run(args) -> int:
    from facecap_bringup import player_node
    params = {"bag": args.bag, "rate": args.rate, "loop": args.loop,
              "start_offset": args.start_offset,
              "wait_for_subscribers": args.wait_for_subscribers,
              "wait_timeout": args.wait_timeout}
    if args.topics:
        params["topics"] = list(args.topics)
    return player_node.run(["facecap play"], params)
