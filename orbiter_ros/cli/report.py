"""``orbiter report RESULTS BAG``: the replay's report (summary.json, plots) from a results bag and its rig bag."""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, compiles, design_of, output_dir

EPILOG = """\
examples:
  orbiter report out/suite/steady-high-load-a/results bags/steady-high-load-a --out out/report
  bag_replay --ros-args -p bag:=bags/startup -p record:=rig_run/results      # nodes started by hand ...
  orbiter report rig_run/results bags/startup --out rig_run/report           # ... then their report

RESULTS is a results bag of the node suite's output topics (/orbiter/loads, /orbiter/state, /orbiter/contact,
/orbiter/wobble, /orbiter/events): orbiter suite's OUT/results, bag_replay's record:=..., or orbiter replay's
results/. BAG is the rig bag that was replayed into it (its pressures and probes; each sample's stamp and crank
angle must be the results' own, or the report is refused naming the sample). The report is orbiter replay's,
made by the same code from these numbers: summary.json (wobble, contacts, lift-off, model vs measured, crank
orders), pressures.png, loads.png, wobble.png, revolutions.png, orders.png (startup.png for a start-up). Give the
design the nodes ran (--config, --set): it sets the natural frequencies, the crank case's points for the probes'
lift-off and the orbit geometry.
"""

PRELOAD = ("orbiter_ros.kernels", "orbiter_ros.report")
"""Imported by ``orbiter`` with SIGINT held, before the command runs."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "report", help=command_help("report"),
        description="Make orbiter replay's report (summary.json and the plots) from a results bag and the rig bag "
        "replayed into it: e.g. of a node-suite run, or of nodes started by hand.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("results", metavar="RESULTS", help="the results bag (folder or .mcap)")
    p.add_argument("bag", metavar="BAG", help="the rig bag that was replayed")
    add_config_arg(p)
    p.add_argument("--out", default=None, help="output directory (default: report/ beside RESULTS)")
    p.add_argument("--force", action="store_true", help="replace an earlier report in --out")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of the lines")
    p.set_defaults(func=compiles(run))


def run(args: argparse.Namespace) -> int:
    from orbiter_ros.cli.replay import result_lines
    from orbiter_ros.errors import OrbiterError
    from orbiter_ros.replay import report_from_results
    from orbiter_ros.report import PLOT_FILES

    results, bag = Path(args.results), Path(args.bag)
    for what, path in (("RESULTS", results), ("BAG", bag)):
        if not path.exists():
            raise OrbiterError(f"{what} {path}: no such bag")
    out = output_dir(Path(args.out) if args.out else results.resolve().parent / "report", "--out")
    written = ["summary.json", *PLOT_FILES.values()]
    earlier = [n for n in written if (out / n).exists()]
    if earlier and not args.force:
        raise OrbiterError(f"{out}: a report exists there ({', '.join(earlier)}); add --force to replace it or "
                           "choose another --out")
    design = design_of(args)
    if earlier:
        for n in earlier:
            (out / n).unlink()
    from orbiter_ros.report import PlotWorker

    plotter = PlotWorker.start()  # half of the plots in a second process (one core: all here)
    with plotter if plotter is not None else contextlib.nullcontext():
        s = report_from_results(results, bag, design, out, plotter=plotter)
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"report of {s['samples']} samples ({s['duration_s']:.3f} s of rig data) of {bag} from {results}"
          + (f" ({s['samples_in_bag'] - s['samples']} samples of the bag not in the results)"
             if s["samples_in_bag"] > s["samples"] else ""))
    for line in result_lines(s):
        print(line)
    print(f"  outputs in {out}/: {' '.join(n for n in written if (out / n).exists())}")
    return 0
