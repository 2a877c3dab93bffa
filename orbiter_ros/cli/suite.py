"""``orbiter suite``: start the ROS 2 node suite and replay a bag through it over DDS."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import shutil
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import (
    add_config_arg,
    compiles,
    default_bag,
    design_of,
    live_viewer_url,
    output_dir,
    output_file,
)

if TYPE_CHECKING:
    from orbiter_ros.model.design import Design
    from orbiter_ros.report import PlotWorker
    from orbiter_ros.suite import DomainProbe

DESIGN_FILE = "design.yaml"
"""The design with the ``--set`` overrides applied, which the nodes load (written only with ``--set``)."""
REPORT_DIR = "report"
"""OUT/report/: the offline replay's report (summary.json, the plots) of the suite's results bag."""
EARLIER = ("results", "logs", "suite_summary.json", DESIGN_FILE, REPORT_DIR)
"""What a run writes into OUT (the results bag, the node logs, the summary, the overridden design, the report)."""


def summary_lines(s: dict[str, Any], out: Path, args: argparse.Namespace) -> str:
    """The summary for a terminal: what was replayed, how fast, lossless or not, latency, CPU per node, outputs."""
    lost = int(s["messages_lost"])
    how = "three nodes in one process" if args.composed else "three node processes"
    lines = [f"replayed {s['samples_published']} samples ({s['bag_duration_s']:.3f} s of rig data) of {s['bag']} "
             f"through the node suite ({how}) in {s['wall_s']:.2f} s: {s['realtime_factor']:.2f}x real time, "
             + ("lossless" if lost == 0 else f"NOT lossless ({lost} messages lost)"),
             "  latency crank sample -> state: " + (
                 f"median {s['latency_median_ms']:.1f} ms, p99 {s['latency_p99_ms']:.1f} ms"
                 if s.get("latency_median_ms") is not None else "none measured (no sample answered)")
             + f"; late samples {s['late_samples']}"]
    if getattr(args, "overrides", None):
        from orbiter_ros.model.design import set_flags

        lines.insert(1, f"  design with{set_flags(args.overrides)} ({DESIGN_FILE})")
    cpu = {n: c["cpu_us_per_sample"] for n, c in {"bag_replay": s.get("cpu", {}), **s.get("node_cpu", {})}.items()
           if c.get("cpu_us_per_sample") is not None}
    if args.composed and len(cpu) > 1:  # each node's report is of the process they share: one figure
        cpu = {"bag_replay": cpu.get("bag_replay"),
               "the three nodes' process": max(v for n, v in cpu.items() if n != "bag_replay")}
    per = [f"{n} {v:.0f}" for n, v in cpu.items() if v is not None]
    if per:
        lines.append(f"  CPU per sample (us): {', '.join(per)}")
    bad = {n: c for n, c in s.get("node_exit_codes", {}).items() if c != 0}
    if bad:
        lines.append(f"  node exit codes: {', '.join(f'{n} {c}' for n, c in bad.items())} (logs in {out / 'logs'})")
    rec = f"results/ ({s['recorded_messages']} messages) " if s.get("record") else ""
    design = f" {DESIGN_FILE}" if (out / DESIGN_FILE).is_file() else ""
    report = f" {REPORT_DIR}/" if (out / REPORT_DIR / "summary.json").is_file() else ""
    lines.append(f"  outputs in {out}/: {rec}suite_summary.json logs/{design}{report}")
    return "\n".join(lines)


PRELOAD = ("orbiter_ros.kernels", "orbiter_ros.suite")
"""Imported by ``orbiter`` with SIGINT held, before the command runs (numba: a Ctrl-C inside it is one line)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "suite", help=command_help("suite"),
        description="Start pressure_ingest, dynamics and monitor as separate ROS 2 processes, play BAG into "
        "them with bag_replay (lossless flow control), record the outputs to OUT/results (MCAP) and print the "
        "replay summary (real-time factor, messages lost, latency crank sample -> state). Node logs: OUT/logs. "
        "OUT/report: orbiter replay's summary.json and plots, made from the results (the offline numbers).",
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
    p.add_argument("--no-record", action="store_true", help="do not write the results bag (nor the report)")
    p.add_argument("--no-report", action="store_true",
                   help="do not write OUT/report/ (by default: orbiter replay's summary.json and plots, made from "
                   "the suite's results bag: the same numbers as the offline replay)")
    p.add_argument("--force", action="store_true",
                   help="replace the outputs of an earlier run in OUT (results/, logs/, suite_summary.json, "
                   "design.yaml, report/)")
    p.add_argument("--json", action="store_true",
                   help="print the whole summary as JSON (as in OUT/suite_summary.json) instead of the lines")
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
    p.add_argument("--quiet", action="store_true", help="no progress bar (shown only on a terminal anyway)")
    p.add_argument("--composed", action="store_true",
                   help="run pressure_ingest, dynamics and monitor as three nodes in ONE process (component-"
                   "container style: less CPU on a small machine); default: three processes")
    p.set_defaults(func=compiles(run))


class ProgressBar:
    """``orbiter suite``'s progress bar on stderr: the samples the suite has answered (``done``) of the bag's, with
    those published and any lost or late; "starting the nodes" until the replay begins."""

    def __init__(self, bag_name: str) -> None:
        from tqdm import tqdm

        self.name = bag_name
        self.bar = tqdm(total=None, unit="sample", desc=f"suite {bag_name}: starting the nodes", leave=False,
                        dynamic_ncols=True, file=sys.stderr)

    def show(self, d: dict[str, int]) -> None:
        if not d:  # the nodes are still starting: the elapsed time goes on
            self.bar.refresh()
            return
        if self.bar.total != d["total"]:
            self.bar.set_description(f"suite {self.name}", refresh=False)
            self.bar.reset(total=d["total"])
        extra = "".join(f", {k} {d[k]}" for k in ("lost", "late") if d.get(k))
        self.bar.set_postfix_str(f"published {d['published']}{extra}", refresh=False)
        self.bar.n = d["done"]
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def write_report(out: Path, bag: Path, design: Design, summary: dict[str, Any], lost: int,
                 plotter: PlotWorker | None = None) -> str | None:
    """OUT/report/ from the suite's results bag (:func:`orbiter_ros.replay.report_from_results`); its path, or None
    with a warning on stderr when it cannot be made (e.g. samples lost: the results do not match the bag)."""
    from orbiter_ros.errors import OrbiterError
    from orbiter_ros.replay import report_from_results

    if lost:
        print(f"suite: warning: no {REPORT_DIR}/: samples were lost, so the results do not hold the bag's samples",
              file=sys.stderr)
        return None
    try:
        report_from_results(out / "results", bag, design, out / REPORT_DIR, run_time_s=summary.get("wall_s"),
                            plotter=plotter)
    except OrbiterError as e:
        print(f"suite: warning: no {REPORT_DIR}/: {e}", file=sys.stderr)
        return None
    return str(out / REPORT_DIR)


def run(args: argparse.Namespace) -> int:
    from orbiter_ros.errors import OrbiterError
    from orbiter_ros.nodes.bag_replay import RATE_MAX, WINDOW_MAX
    from orbiter_ros.suite import DomainProbe, ros_env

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
    earlier = [n for n in EARLIER if (out / n).exists()]
    if earlier and not args.force:  # before the nodes start, not after their discovery
        raise OrbiterError(f"{out}: outputs of an earlier run exist ({', '.join(earlier)}); add --force to replace "
                           "them or choose another --out")
    for n in earlier:
        if (out / n).is_dir():
            shutil.rmtree(out / n)
        else:
            (out / n).unlink()
    # the look at the ROS domain for another run (3 s) starts now: the design's checks and kernels, and the nodes'
    # start-ups (held at their gates until it answers), go on meanwhile
    with DomainProbe(ros_env()) as probe:
        return _run(args, bag, out, target, probe)


def _run(args: argparse.Namespace, bag: Path, out: Path, target: str, probe: DomainProbe) -> int:
    """:func:`run` from the design on, its domain probe looking."""
    from orbiter_ros.kernels import load_all
    from orbiter_ros.suite import run_replay

    design = design_of(args)
    design_file = args.config or ""
    if args.overrides:  # the nodes take a design file: the one with the --set overrides applied, kept with the results
        from orbiter_ros.model.design import design_yaml

        out.mkdir(parents=True, exist_ok=True)
        (out / DESIGN_FILE).write_text(design_yaml(args.config, args.overrides), encoding="utf-8")
        design_file = str((out / DESIGN_FILE).resolve())
    load_all(design)  # compiled here if stale (said on stderr), so the nodes load them from the cache
    report = not args.no_record and not args.no_report
    from orbiter_ros.report import PlotWorker

    # the report's plots: half of them in a second process, started now so that its imports are done by then
    plotter = PlotWorker.start() if report else None
    bar = ProgressBar(bag.name) if not args.quiet and sys.stderr.isatty() else None  # a bar is for a terminal
    with plotter if plotter is not None else contextlib.nullcontext():
        try:
            summary = run_replay(bag, out, rate=args.rate, design_file=design_file, window=args.window,
                                 record=not args.no_record, composed=args.composed,
                                 monitor_params={"rerun": target, "rerun_every_n": args.rrd_every} if target else None,
                                 progress=bar.show if bar is not None else None, probe=probe)
        finally:
            if bar is not None:
                bar.close()
        lost = int(summary["messages_lost"])
        if report:
            summary["report"] = write_report(out, bag, design, summary, lost, plotter)
            (out / "suite_summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(summary, indent=2) if args.json else summary_lines(summary, out, args))
    if lost:
        what = (f"{lost} of {summary['samples_published']} samples got no answer from the suite" if lost > 0 else
                f"{-lost} more answers than the {summary['samples_published']} samples published")
        print(f"suite: not lossless: {what} (messages_lost); the node logs in {out / 'logs'} say why",
              file=sys.stderr)
    return 0 if lost == 0 else 1
