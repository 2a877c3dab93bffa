"""``orbiter suite``: start the ROS 2 node suite and replay a bag through it over DDS."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from orbiter_ros.cli._common import add_config_arg, default_bag


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "suite", help="run the ROS 2 node suite (ingest, dynamics, monitor, bag replay) on a bag",
        description="Start pressure_ingest, dynamics and monitor as separate ROS 2 processes, play BAG into "
        "them with bag_replay (lossless flow control), record the outputs to OUT/results (MCAP) and print the "
        "replay summary (real-time factor, messages lost, latency crank sample -> state). Node logs: OUT/logs.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  orbiter suite                         # bundled bag, as fast as lossless allows\n"
        "  orbiter suite BAG --rate 1.0          # real time\n"
        "  ROS_DOMAIN_ID=7 orbiter suite BAG     # on another ROS domain\n\n"
        "The nodes also run on their own: pressure_ingest, dynamics, monitor, bag_replay (console scripts,\n"
        "parameters with --ros-args -p NAME:=VALUE or --params-file config/nodes.yaml).",
    )
    p.add_argument("bag", nargs="?", default=None, help="rig bag (default: the bundled steady-high-load-a bag)")
    add_config_arg(p)
    p.add_argument("--out", default=None, help="output directory (default out/suite/<bag name>)")
    p.add_argument("--rate", type=float, default=0.0,
                   help="playback rate factor: 1.0 real time, 0 = as fast as lossless lock-step allows (default)")
    p.add_argument("--window", type=int, default=200, help="samples in flight for flow control (default 200)")
    p.add_argument("--no-record", action="store_true", help="do not write the results bag")
    p.add_argument("--composed", action="store_true",
                   help="run pressure_ingest, dynamics and monitor as three nodes in ONE process (component-"
                   "container style: less CPU on a small machine); default: three processes")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from orbiter_ros.suite import run_replay

    bag = Path(args.bag) if args.bag else default_bag()
    out = Path(args.out) if args.out else Path("out") / "suite" / bag.name
    summary = run_replay(bag, out, rate=args.rate, design_file=args.config or "", window=args.window,
                         record=not args.no_record, composed=args.composed)
    print(json.dumps(summary, indent=2))
    return 0 if summary["messages_lost"] == 0 else 1
