"""``orbiter replay``: the main job — a rig bag through the model, offline, with its report."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from orbiter_ros.cli._common import (
    DEFAULT_BAG,
    add_config_arg,
    compiles,
    default_bag,
    live_viewer_url,
    output_dir,
)
from orbiter_ros.errors import OrbiterError

EPILOG = f"""\
examples:
  orbiter replay                          # the bundled {DEFAULT_BAG} bag -> out/replay/{DEFAULT_BAG}/
  orbiter replay bags/startup --out out/startup
  orbiter replay BAG --spawn              # ... and watch it in a live Rerun viewer
  orbiter replay BAG --connect rerun+http://127.0.0.1:9876/proxy

writes into --out:
  results/          rosbag2 (MCAP) with the node suite's output topics (/orbiter/state, ...)
  recording.rrd     Rerun recording (open with: rerun recording.rrd)
  summary.json      frequencies, per-revolution wobble, contact duty/events/peaks, model vs measured
  pressures.png, loads.png, wobble.png   the analogues of the paper's Fig. 5, 6 and 7
  revolutions.png   per-revolution trends over the whole run: shaft speed, max tilt, z_o range,
                    contact duty (the partial first revolution, e.g. a start from rest, marked)

Ctrl-C stops at the next chunk; everything written so far stays readable.
"""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "replay", help="replay a rig bag through the model offline (results bag, Rerun recording, report)",
        description="Run the pipeline (pressure ingest -> constrained Newmark dynamics -> monitor) over a rig "
        "bag in one process, without DDS; the same numbers as the ROS node suite.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("bag", nargs="?", default=None, help=f"rig bag directory (default: bundled {DEFAULT_BAG})")
    add_config_arg(p)
    p.add_argument("--out", default=None, help="output directory (default out/replay/<bag name>)")
    p.add_argument("--force", action="store_true", help="replace the outputs of an earlier run in --out")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true",
                   help="also stream to a newly spawned Rerun viewer (needs a display; without one, or if the viewer "
                   "does not come up, a warning and the .rrd only)")
    g.add_argument("--connect", metavar="URL", default=None,
                   help="also stream to a running Rerun viewer at URL (rerun+http://HOST:9876/proxy); start the "
                   "viewer first (`rerun`): if none answers there, a warning and the replay writes the .rrd only")
    p.add_argument("--no-rrd", action="store_true", help="do not write recording.rrd")
    p.add_argument("--rrd-every", type=int, default=1, metavar="N",
                   help="Rerun recording/viewer: every N-th sample of the per-sample signals (contact changes and "
                        "events stay exact; the results bag and report keep every sample). An hour of rig data "
                        "is ~2.6 GB of .rrd at N=1; N=4 still draws 4-5 points per revolution at 60 Hz and 1080 Hz "
                        "sampling, so it suits long bags watched for trends (default 1)")
    p.add_argument("--scheme", choices=("stabilised", "paper"), default=None,
                   help="time-integration scheme (default: the design's, normally 'stabilised')")
    p.add_argument("--max-samples", type=int, default=0, help="stop after N samples (0 = whole bag)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=compiles(run))


def run(args: argparse.Namespace) -> int:
    import shutil

    from orbiter_ros.model.design import load_design
    from orbiter_ros.replay import ReplayOptions, replay
    from orbiter_ros.report import PLOT_FILES

    if args.max_samples < 0:
        raise OrbiterError(f"--max-samples must be >= 0 (0 = the whole bag), got {args.max_samples}")
    if args.rrd_every < 1:
        raise OrbiterError(f"--rrd-every must be >= 1, got {args.rrd_every}")
    if args.connect is not None:
        from orbiter_ros.adapters.rerun_log import check_viewer_url

        check_viewer_url(args.connect)  # before any work
    design = load_design(args.config)
    bag = Path(args.bag) if args.bag else default_bag()
    out = output_dir(Path(args.out) if args.out else Path("out") / "replay" / bag.name, "--out")
    # a batch job does not wait for a viewer that is not there (Rerun would stall ~5 s at the start and ~35 s
    # at the end, then drop the stream): the recording goes to the .rrd only
    rrd_note = f"open {out / 'recording.rrd'} with `rerun` afterwards" if not args.no_rrd else "no recording (--no-rrd)"
    connect = live_viewer_url(args.spawn, args.connect, "replay", f"not streaming to it: {rrd_note}")
    earlier = [n for n in ("results", "recording.rrd") if (out / n).exists()]
    if earlier and not args.force:
        raise OrbiterError(f"{out}: outputs of an earlier run exist ({', '.join(earlier)}); "
                           "add --force to replace them or choose another --out")
    if args.force:  # all of the earlier run's outputs: the directory never mixes two runs
        for name in ("results", "recording.rrd", "summary.json", *PLOT_FILES.values()):
            t = out / name
            if t.is_dir():
                shutil.rmtree(t)
            elif t.exists():
                t.unlink()
    opts = ReplayOptions(out_dir=out, rrd=not args.no_rrd, connect_url=connect,
                         scheme=args.scheme, max_samples=args.max_samples, progress=not args.quiet,
                         rrd_every=args.rrd_every)
    s = replay(bag, design, opts)
    for w in s.get("warnings", []):
        print(f"orbiter replay: warning: {w}", file=sys.stderr)
    status = f"INTERRUPTED by {s['stopped_by']} after" if s["interrupted"] else "replayed"
    print(f"{status} {s['samples']} samples ({s['duration_s']:.3f} s of rig data) of {bag} in "
          f"{s['run_time_s']:.2f} s: {s['realtime_factor']:.1f}x real time end to end")
    tm = s["timings"]
    print(f"  streaming loop {tm['stream_s']:.2f} s ({s['stream_realtime_factor']:.1f}x real time: read "
          f"{tm['read_s']:.2f}, waiting for the pipeline {tm['wait_s']:.2f}, results bag {tm['results_bag_s']:.2f}, "
          f"rerun {tm['rerun_s']:.2f}, report {tm['report_s']:.2f} s; the pipeline's thread {tm['pipeline_s']:.2f} s)"
          f"; set-up {tm['setup_s']:.2f} s, plots {tm['plots_s']:.2f} s")
    w = s.get("wobble") or {}
    if w.get("max_tilt_rad") is not None:
        print(f"  max tilt {w['max_tilt_rad'] * 1e3:.4f} mrad, z_o in [{w['z_o_min_m'] * 1e6:.2f}, "
              f"{w['z_o_max_m'] * 1e6:.2f}] um over {w['complete_revolutions']} complete revolutions")
    for fam, c in (s.get("contacts") or {}).items():
        if c["duty"] > 0:
            print(f"  contact {fam:10s} duty {c['duty'] * 100:5.1f} %  events {c['events']:5d}  "
                  f"peak {c['peak_force_N']:9.1f} N")
    mvm = s.get("model_vs_measured")
    if mvm:
        print("  model - measured RMS: " + ", ".join(
            f"{k} {mvm[k]['rms'] * (1e6 if k == 'z_o_m' else 1e3):.3f} {'um' if k == 'z_o_m' else 'mrad'}"
            for k in ("z_o_m", "theta_x_rad", "theta_y_rad") if k in mvm))
    outputs = ("results/", "recording.rrd", "summary.json", *PLOT_FILES.values())
    written = [n for n in outputs if (out / n.rstrip("/")).exists()]
    print(f"  outputs in {out}/: {' '.join(written)}")
    if s["interrupted"]:
        print(f"  stopped at sample stamp {s['last_sample_stamp_ns']} (t = {s['last_sample_t_s']:.4f} s)")
    json.dumps(s)  # summary is JSON-safe
    return 130 if s["interrupted"] else 0
