"""``orbiter suite``: start the ROS 2 node suite and replay a bag through it over DDS."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from orbiter_ros.cli._common import (
    add_config_arg,
    compiles,
    default_bag,
    live_viewer_url,
    output_dir,
    output_file,
)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "suite", help="run the ROS 2 node suite (ingest, dynamics, monitor, bag replay) on a bag",
        description="Start pressure_ingest, dynamics and monitor as separate ROS 2 processes, play BAG into "
        "them with bag_replay (lossless flow control), record the outputs to OUT/results (MCAP) and print the "
        "replay summary (real-time factor, messages lost, latency crank sample -> state). Node logs: OUT/logs.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  orbiter suite                         # bundled bag, as fast as lossless allows\n"
        "  orbiter suite BAG --rate 1.0          # real time\n"
        "  orbiter suite BAG --spawn             # watch the monitor's model vs measured wobble live in Rerun\n"
        "  orbiter suite BAG --rrd-every 4 --connect rerun+http://HOST:9876/proxy   # a viewer elsewhere\n"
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
    g = p.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true",
                   help="the monitor node logs to a newly spawned Rerun viewer (the offline recording's layout)")
    g.add_argument("--connect", metavar="URL", default=None,
                   help="... to a running Rerun viewer at URL (start it first: if none answers, a warning and the "
                   "monitor runs without a Rerun log)")
    g.add_argument("--rrd", metavar="FILE", default=None, help="... to a Rerun recording FILE (.rrd)")
    p.add_argument("--rrd-every", type=int, default=1, metavar="N",
                   help="the monitor's Rerun log: every N-th sample of the per-sample signals (events exact; the "
                   "topics and results bag keep every sample; default 1)")
    p.add_argument("--composed", action="store_true",
                   help="run pressure_ingest, dynamics and monitor as three nodes in ONE process (component-"
                   "container style: less CPU on a small machine); default: three processes")
    p.set_defaults(func=compiles(run))


def run(args: argparse.Namespace) -> int:
    from orbiter_ros.errors import OrbiterError
    from orbiter_ros.nodes.bag_replay import RATE_MAX, WINDOW_MAX
    from orbiter_ros.suite import run_replay

    if not (math.isfinite(args.rate) and 0.0 <= args.rate <= RATE_MAX):
        raise OrbiterError(f"--rate must be in [0, {RATE_MAX:g}] (1 = real time, 0 = as fast as lossless lock-step "
                           f"allows), got {args.rate}")
    if not 1 <= args.window <= WINDOW_MAX:
        raise OrbiterError(f"--window must be in [1, {WINDOW_MAX}] samples in flight, got {args.window}")
    if args.rrd_every < 1:
        raise OrbiterError(f"--rrd-every must be >= 1, got {args.rrd_every}")
    if args.rrd is not None and not args.rrd.endswith(".rrd"):
        raise OrbiterError(f"--rrd: a Rerun recording file name ends in .rrd, got {args.rrd!r}")
    if args.rrd is not None:
        output_file(args.rrd, "--rrd")
    # no viewer answering: the monitor goes without (Rerun's gRPC sink, connecting, held the monitor back: the
    # lock-step suite ran at 0.36x real time and the monitor had to be killed at the end)
    # a spawned viewer is started here (it outlives the nodes), and the monitor connects to it
    connect = live_viewer_url(args.spawn, args.connect, "suite",
                              "not streaming to it: the monitor runs without a Rerun log (start the viewer first)")
    target = f"connect:{connect}" if connect else str(Path(args.rrd).resolve()) if args.rrd else ""
    bag = Path(args.bag) if args.bag else default_bag()
    out = output_dir(Path(args.out) if args.out else Path("out") / "suite" / bag.name, "--out")
    from orbiter_ros.kernels import load_all
    from orbiter_ros.model.design import load_design

    load_all(load_design(args.config))  # compiled here if stale (said on stderr), so the nodes load them from the cache
    summary = run_replay(bag, out, rate=args.rate, design_file=args.config or "", window=args.window,
                         record=not args.no_record, composed=args.composed,
                         monitor_params={"rerun": target, "rerun_every_n": args.rrd_every} if target else None)
    print(json.dumps(summary, indent=2))
    lost = int(summary["messages_lost"])
    if lost:
        what = (f"{lost} of {summary['samples_published']} samples got no answer from the suite" if lost > 0 else
                f"{-lost} more answers than the {summary['samples_published']} samples published")
        print(f"suite: not lossless: {what} (messages_lost); the node logs in {out / 'logs'} say why",
              file=sys.stderr)
    return 0 if lost == 0 else 1
