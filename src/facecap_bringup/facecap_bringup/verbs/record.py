"""``facecap record -o OUT.mcap [TOPICS...]``: the ``recorder`` node, in this process."""
from __future__ import annotations


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "record", help="record topics to a rosbag2-compatible .mcap bag (Ctrl-C to stop)",
        description="Record topics to a rosbag2-compatible MCAP bag until Ctrl-C. Without "
                    "TOPICS, every /facecap/... topic that appears is recorded.")
    p.add_argument("topics", nargs="*", metavar="TOPIC", help="topics to record")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap", help="bag to write")
    p.add_argument("--force", action="store_true", help="replace an existing OUT.mcap")
    p.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4",
                   help="chunk compression (default: lz4; zstd is smaller but too slow for "
                        "live 1080p60)")
    p.set_defaults(func=run)


def run(args) -> int:
    from facecap_bringup import recorder_node
    from facecap_common.outputs import check_output

    check_output(args.output, args.force, "bag")   # before ROS starts: one line, exit 2
    params = {"output": args.output, "compression": args.compression, "overwrite": args.force}
    if args.topics:
        params["topics"] = list(args.topics)
    return recorder_node.run(["facecap record"], params)
