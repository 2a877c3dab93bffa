"""``orbiter recover BAG OUT``: the complete part of an MCAP recording cut short, as a new bag."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from orbiter_ros.cli import command_help

EPILOG = """\
examples:
  orbiter recover rig_run_0412/ rig_run_0412_recovered     # a bag folder whose recording was cut short
  orbiter recover rig_run_0412/rig_run_0412_0.mcap recovered
  orbiter bag-info recovered && orbiter replay recovered

A recording stopped by a crash, a kill -9 or a power cut has no MCAP summary, footer or end magic (rosbag2
writes them at the close), and `orbiter replay` / `bag-info` refuse it ("cannot read bag ... File end magic
is invalid"). This reads the file's records in order, keeps every message that is whole (raw bytes, log
times, topics, types as recorded), stops at the first record cut short or damaged (CRC, decompression),
and writes them to OUT, a new rosbag2 MCAP bag (it must not exist). It prints what it recovered and where
the readable part ends; exit 2 when not one message is whole. The last sample may lack some of its topics
(`orbiter bag-info OUT` says so); the replay stops at the last complete one.
"""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "recover", help=command_help("recover"),
        description="Read an MCAP recording that was cut short (no summary or footer: the recorder was killed) "
        "record by record, and write every complete message to a new rosbag2 bag that replay and bag-info read.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("bag", metavar="BAG", help="the recording: a bag folder with one .mcap file, or the .mcap file")
    p.add_argument("out", metavar="OUT", help="the new bag folder to write (must not exist)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the line")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from orbiter_ros.adapters.recover import mcap_file, recover_mcap

    src = Path(args.bag)
    total = 2 * mcap_file(src).stat().st_size  # two passes: where it stops, then the copy
    with tqdm(total=total, unit="B", unit_scale=True, desc=f"recover {src.name}", leave=False,
              dynamic_ncols=True, disable=None) as bar:
        r = recover_mcap(src, Path(args.out), progress=lambda n: bar.update(n - bar.n))
    if args.json:
        print(json.dumps({"source": str(r.source), "bag": str(r.bag), "messages": r.messages, "topics": r.topics,
                          "start_ns": r.start_ns, "end_ns": r.end_ns, "bytes_read": r.bytes_read,
                          "bytes_total": r.bytes_total, "stopped": r.stopped, "dropped": r.dropped,
                          "damaged_chunk_at": r.damaged_chunk_at, "damaged_chunk_kept": r.damaged_chunk_kept}))
    else:
        print(r.line())
        for t, n in sorted(r.topics.items()):
            print(f"  {t}: {n} messages")
    if r.stopped is None:
        print(f"orbiter recover: {src} was complete; {r.bag} is a plain copy of its messages", file=sys.stderr)
    return 0
