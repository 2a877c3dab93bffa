"""``orbiter replay``: the main job — a rig bag through the model, offline, with its report."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import itertools
import json
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from orbiter_ros.cli import command_help, sigint_held
from orbiter_ros.cli._common import (
    DEFAULT_BAG,
    add_config_arg,
    compiles,
    default_bag,
    design_of,
    live_viewer_url,
    output_dir,
)
from orbiter_ros.errors import OrbiterError

if TYPE_CHECKING:
    from orbiter_ros.model.design import Design
    from orbiter_ros.report import PlotWorker

EPILOG = f"""\
examples:
  orbiter replay                          # the bundled {DEFAULT_BAG} bag -> out/replay/{DEFAULT_BAG}/
  orbiter replay bags/startup --out out/startup
  orbiter replay BAG --spawn              # ... and watch it in a live Rerun viewer
  orbiter replay BAG --connect rerun+http://127.0.0.1:9876/proxy
  orbiter replay bags/*/ --out out/sweep   # several bags: out/sweep/<bag name>/ each, out/sweep/runs.csv, runs.png
  orbiter replay bags/startup --set contacts.crank_case.clearance_m=40e-6 --out out/cc40   # another design
  orbiter replay bags/startup --sweep contacts.crank_case.clearance_m=40e-6,60e-6,80e-6 --out out/cc
  orbiter replay bags/startup --sweep contacts.crank_case.clearance_m=20e-6,30e-6,40e-6,50e-6,60e-6,70e-6,80e-6 \
      --no-plots --no-rrd --out out/cc7   # the comparison (runs.csv, runs.png) only: ~0.4 s a run, not ~2
  orbiter replay bags/startup --sweep contacts.crank_case.clearance_m=40e-6,80e-6 \\
      --sweep 'seals[0].stiffness_N_per_m2=5e6,10e6' --out out/grid    # a grid: every pair of values, 4 runs

writes into --out:
  results/          rosbag2 (MCAP) with the node suite's output topics (/orbiter/state, ...)
  recording.rrd     Rerun recording (open with: rerun recording.rrd)
  summary.json      frequencies, per-revolution wobble, contact duty/events/peaks, each family's first
                    contact and last release, the lift-off from the crank case (model and probes),
                    model vs measured
  pressures.png, loads.png, wobble.png   the analogues of the paper's Fig. 5, 6 and 7
  revolutions.png   per-revolution trends over the whole run: shaft speed, max tilt, z_o range,
                    contact duty (the partial first revolution, e.g. a start from rest, marked)
  orders.png        the wobble by crank order: z_o, theta_x, theta_y amplitude at orders 1, 2, ... of the
                    crank angle, model and measured (synchronous average of the last 50 revolutions)
  startup.png       a start-up only: its start at full resolution vs time (speed, pressures, F_z,
                    z_o, tilt, contact forces), the lift-off and first contacts marked

With several bags, each gets its own folder under --out, a bag that fails is reported and the others
still run (exit 2 if any failed), and runs.csv compares them: one row per bag (max tilt, z_o range,
model-vs-measured RMS, lift-off, contact duty / events / peak force per family; SI units, named in the
header), and runs.png draws them side by side. --sweep FIELD=V1,V2,... does the same for each value of one
design field: <out>/<bag name>/<name>=<V>/ each (name: the field's last part), the field a column of runs.csv.
Repeated, --sweep makes a grid: every combination of the fields' values, <out>/<bag name>/<name1>=<V1>/<name2>=<V2>/
each, runs.png against the first numeric field with a line per value of the others; two numeric fields also
make grid.png, maps of the errors, the max tilt and the z_o range over the grid.

Ctrl-C stops at the next chunk; everything written so far stays readable.
"""


PRELOAD = ("orbiter_ros.kernels", "orbiter_ros.report")
"""Imported by ``orbiter`` with SIGINT held, before the command runs; the rest of the replay's imports are held in
:func:`run`, once the plot worker has started (its own imports overlap them)."""
REPLAY_IMPORTS = ("orbiter_ros.replay", "orbiter_ros.pipeline", "orbiter_ros.adapters.bag",
                  "orbiter_ros.adapters.results", "orbiter_ros.adapters.rerun_log")
"""numba, rerun and rosbags: ~0.5 s of imports, SIGINT held (a Ctrl-C in them is one line, exit 130)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "replay", help=command_help("replay"),
        description="Run the pipeline (pressure ingest -> constrained Newmark dynamics -> monitor) over a rig "
        "bag in one process, without DDS; the same numbers as the ROS node suite.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("bag", nargs="*", default=None, metavar="BAG",
                   help=f"rig bag directory, or several (default: bundled {DEFAULT_BAG})")
    add_config_arg(p)
    p.add_argument("--out", default=None, help="output directory (default out/replay/<bag name>); with several bags "
                   "their parent (default out/replay): <out>/<bag name>/ each, and <out>/runs.csv")
    p.add_argument("--sweep", metavar="FIELD=V1,V2,...", action="append", default=[],
                   help="replay each bag once per value of one design field (as --set FIELD=V, after the --set "
                   "overrides): <out>/<bag name>/<name>=<V>/ each (name: FIELD's last part, e.g. clearance_m=40e-6), "
                   "compared in <out>/runs.csv and runs.png (default out out/replay); e.g. --sweep "
                   "contacts.crank_case.clearance_m=40e-6,60e-6,80e-6. Repeat it for a grid: every combination, "
                   "<out>/<bag name>/<name1>=<V1>/<name2>=<V2>/")
    p.add_argument("--force", action="store_true", help="replace the outputs of an earlier run in --out")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--spawn", action="store_true",
                   help="also stream to a newly spawned Rerun viewer (needs a display; without one, or if the viewer "
                   "does not come up, a warning and the .rrd only)")
    g.add_argument("--connect", metavar="URL", default=None,
                   help="also stream to a running Rerun viewer at URL (rerun+http://HOST:9876/proxy); start the "
                   "viewer first (`rerun`): if none answers there, a warning and the replay writes the .rrd only")
    p.add_argument("--no-rrd", action="store_true", help="do not write recording.rrd")
    p.add_argument("--no-plots", action="store_true",
                   help="do not draw each run's plots (pressures.png, ..., startup.png): summary.json, the results bag "
                   "and the recording as usual, and with several runs runs.csv, runs.png (and grid.png): a sweep "
                   "compared in a fraction of the time (the plots are most of a short bag's)")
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
    from orbiter_ros.report import PlotWorker

    # the plots are most of a short bag's time: half of them in a second process, started now so that its imports
    # overlap ours and the set-up (one core: all drawn here)
    plotter = None if args.no_plots else PlotWorker.start()
    with plotter if plotter is not None else contextlib.nullcontext():
        with sigint_held() as held:
            for name in REPLAY_IMPORTS:
                importlib.import_module(name)
        if held:
            raise KeyboardInterrupt  # `orbiter replay: interrupted`, exit 130; the worker is shut down
        return _run(args, plotter)


def _run(args: argparse.Namespace, plotter: PlotWorker | None) -> int:
    from orbiter_ros.adapters.bag import not_a_bag

    if args.max_samples < 0:
        raise OrbiterError(f"--max-samples must be >= 0 (0 = the whole bag), got {args.max_samples}")
    if args.rrd_every < 1:
        raise OrbiterError(f"--rrd-every must be >= 1, got {args.rrd_every}")
    if args.connect is not None:
        from orbiter_ros.adapters.rerun_log import check_viewer_url

        check_viewer_url(args.connect)  # before any work
    design = design_of(args)
    bags = [Path(b) for b in args.bag] if args.bag else [default_bag()]
    sweep = parse_sweeps(args.sweep)
    if len(bags) == 1 and not sweep:
        out = output_dir(Path(args.out) if args.out else Path("out") / "replay" / bags[0].name, "--out")
        connect = _connect(args, out)
        return _replay_one(args, design, bags[0], out, connect, plotter)[0]
    # before any work, not found after the others' minutes: a missing bag, or bags/* with the .json sidecars
    if odd := [f"{b} ({why})" for b in bags if (why := not_a_bag(b))]:
        raise OrbiterError(f"not a bag: {'; '.join(odd)}; a bag is a rosbag2 folder or an .mcap/.db3 file "
                           "(bags/*/ picks the folders only)")
    names = [b.resolve().name for b in bags]
    if len(set(names)) < len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise OrbiterError(f"several bags named {', '.join(twice)}: each bag's outputs go to <out>/<bag name>/; "
                           "replay them in separate runs with their own --out")
    parent = output_dir(Path(args.out) if args.out else Path("out") / "replay", "--out")
    runs = batch_runs(args, design, bags, names, parent, sweep)  # each design checked before any work
    taken = [r.label for r in runs if _earlier_outputs(r.out)]
    if taken and not args.force:  # before any work, not one error per bag
        raise OrbiterError(f"{parent}: outputs of an earlier run exist for {', '.join(taken)}; add --force to replace "
                           "them or choose another --out")
    from orbiter_ros.report import sweep_names

    connect = _connect(args, parent / "/".join(["<bag name>", *(f"{n}=<value>" for n in sweep_names(list(sweep)))]))
    rows: list[dict[str, object]] = []
    rc = 0
    for i, r in enumerate(runs):
        head = {"bag": str(r.bag), "run": r.label, **r.columns}
        try:  # the line too: a Ctrl-C as it is written is this bag's
            print(f"[{i + 1}/{len(runs)}] {r.bag}" + (f"  {r.label}" if sweep else ""), flush=True)
            code, s = _replay_one(args, r.design, r.bag, r.out, connect, plotter)
        except OrbiterError as e:
            print(f"orbiter replay: error: {e}", file=sys.stderr, flush=True)
            rows.append({**head, "error": str(e)})
            rc = 2
            continue
        except KeyboardInterrupt:  # Ctrl-C outside a replay's loop (its set-up): the bags done are compared
            rows.append({**head, "error": "interrupted"})
            rc = 130
            break
        rows.append({**head, **runs_row(r.bag, s)})
        if code == 130:  # Ctrl-C: the bags after this one are not started
            rc = 130
            break
    csv_path = parent / "runs.csv"
    write_runs_csv(csv_path, rows, list(sweep))
    print(runs_table(rows))
    where = str(csv_path)
    if any("samples" in r for r in rows):
        from orbiter_ros.report import is_grid, plot_grid, plot_runs

        where += f" and {plot_runs(rows, parent / 'runs.png', list(sweep))}"
        done = [r for r in rows if "samples" in r]
        if is_grid(done, list(sweep)):
            where += f", the grid's maps in {plot_grid(done, list(sweep), parent / 'grid.png')}"
    what = "runs" if sweep else "bags"
    print(f"{sum('error' not in r for r in rows)} of {len(runs)} {what} replayed; comparison in {where}")
    return rc


@dataclass(frozen=True)
class BatchRun:
    """One replay of a batch: a bag with a design, into its own folder; ``label`` names it in runs.csv, the table
    and runs.png; ``columns``: runs.csv's extra columns (the swept field and its value)."""

    bag: Path
    design: Design
    out: Path
    label: str
    columns: dict[str, object]


SWEEP_VALUE = re.compile(r"^[A-Za-z0-9.+_-]+$")
"""A swept value names a folder: a number or a word."""


def _sweep_key(value: str) -> object:
    """What a swept value means, to find one given twice: a number by its value (``40e-6`` is ``4e-5``), else the
    word."""
    try:
        return float(value)
    except ValueError:
        return value


def parse_sweep(text: str) -> tuple[str, list[str]]:
    """``--sweep FIELD=V1,V2,...`` into the field and its values (each a number or a word)."""
    field_, eq, rest = text.partition("=")
    values = [v.strip() for v in rest.split(",")]
    if not eq or not field_.strip() or not all(values):
        raise OrbiterError(f"--sweep {text!r}: expected FIELD=V1,V2,..., e.g. "
                           "contacts.crank_case.clearance_m=40e-6,60e-6,80e-6")
    if bad := [v for v in values if not SWEEP_VALUE.match(v)]:
        raise OrbiterError(f"--sweep {text!r}: value {bad[0]!r}: each value names a folder, so a number or a word "
                           "(letters, digits, . + - _); a list field is overridden with --set")
    seen: dict[object, str] = {}
    for v in values:
        key = _sweep_key(v)
        if key in seen:
            same = "" if seen[key] == v else f" ({seen[key]} and {v} are the same number)"
            raise OrbiterError(f"--sweep {text!r}: a value is given twice{same}")
        seen[key] = v
    return field_.strip(), values


def parse_sweeps(texts: Sequence[str]) -> dict[str, list[str]]:
    """Every ``--sweep`` of the command line: field -> values, in the order given (a grid when there are several)."""
    sweep: dict[str, list[str]] = {}
    for text in texts:
        field_, values = parse_sweep(text)
        if field_ in sweep:
            raise OrbiterError(f"--sweep {text!r}: {field_} is swept twice; give all its values in one --sweep")
        sweep[field_] = values
    return sweep


def batch_runs(args: argparse.Namespace, design: Design, bags: list[Path], names: list[str], parent: Path,
               sweep: dict[str, list[str]]) -> list[BatchRun]:
    """The replays of a batch: each bag with the design, or with each combination of the swept fields' values (the
    first field's outermost; every design loaded and checked now, so that a bad value is an error before any
    replay)."""
    if not sweep:
        return [BatchRun(b, design, parent / n, n, {}) for b, n in zip(bags, names, strict=True)]
    from orbiter_ros.report import sweep_names

    fields = list(sweep)
    short = sweep_names(fields)
    combos = list(itertools.product(*sweep.values()))
    designs = [_swept_design(args, sweep, dict(zip(fields, c, strict=True))) for c in combos]
    runs = []
    for b, n in zip(bags, names, strict=True):
        for d, c in zip(designs, combos, strict=True):
            parts = [f"{s}={v}" for s, v in zip(short, c, strict=True)]
            runs.append(BatchRun(b, d, parent.joinpath(n, *parts), " ".join([n] * (len(bags) > 1) + parts),
                                 dict(zip(fields, c, strict=True))))
    return runs


def _swept_design(args: argparse.Namespace, sweep: dict[str, list[str]], values: dict[str, str]) -> Design:
    """The design of ``--config`` and ``--set`` with one combination of the swept ``values``; a value the design
    refuses is named with its ``--sweep`` (not as a ``--set`` the user never typed)."""
    from orbiter_ros.errors import DesignError
    from orbiter_ros.model.design import load_design

    try:
        return load_design(args.config, [*args.overrides, *(f"{f}={v}" for f, v in values.items())])
    except DesignError as e:
        f = e.field if e.field in values else None
        if e.field.startswith("<"):  # the file itself (read before any value)
            raise
        if f is None:  # a check across fields (or of another field) that these values fail
            given = ", ".join(f"{k}={v}" for k, v in values.items())
            raise OrbiterError(f"--sweep values {given}: {e.field}: {e.reason}") from None
        raise OrbiterError(f"--sweep {f}={','.join(sweep[f])}: {f}={values[f]}: {e.reason}") from None


def _connect(args: argparse.Namespace, out: Path) -> str | None:
    # a batch job does not wait for a viewer that is not there (Rerun would stall ~5 s at the start and ~35 s
    # at the end, then drop the stream): the recording goes to the .rrd only
    rrd_note = f"open {out / 'recording.rrd'} with `rerun` afterwards" if not args.no_rrd else "no recording (--no-rrd)"
    return live_viewer_url(args.spawn, args.connect, "replay", f"not streaming to it: {rrd_note}")


def _earlier_outputs(out: Path) -> list[str]:
    """The outputs of an earlier run in ``out`` that this one would not replace without ``--force``."""
    return [n for n in ("results", "recording.rrd") if (out / n).exists()]


def _replay_one(args: argparse.Namespace, design: Design, bag: Path, out: Path,
                connect: str | None, plotter: PlotWorker | None = None) -> tuple[int, dict[str, Any]]:
    """One bag into ``out``; prints its summary lines. Returns (exit code, summary)."""
    import shutil

    from orbiter_ros.replay import ReplayOptions, replay
    from orbiter_ros.report import PLOT_FILES

    earlier = _earlier_outputs(out)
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
                         rrd_every=args.rrd_every, plotter=plotter, plots=not args.no_plots)
    s = replay(bag, design, opts)
    for w in s.get("warnings", []):
        print(f"orbiter replay: warning: {w}", file=sys.stderr)
    status = f"INTERRUPTED by {s['stopped_by']} after" if s["interrupted"] else "replayed"
    print(f"{status} {s['samples']} samples ({s['duration_s']:.3f} s of rig data) of {bag} in "
          f"{s['run_time_s']:.2f} s: {s['realtime_factor']:.1f}x real time end to end")
    if design.overrides:
        print(f"  design {design.name}{design.with_overrides}")
    tm = s["timings"]
    print(f"  streaming loop {tm['stream_s']:.2f} s ({s['stream_realtime_factor']:.1f}x real time: read "
          f"{tm['read_s']:.2f}, waiting for the pipeline {tm['wait_s']:.2f}, results bag {tm['results_bag_s']:.2f}, "
          f"rerun {tm['rerun_s']:.2f}, report {tm['report_s']:.2f} s; the pipeline's thread {tm['pipeline_s']:.2f} s)"
          f"; set-up {tm['setup_s']:.2f} s, plots {tm['plots_s']:.2f} s")
    for line in result_lines(s):
        print(line)
    outputs = ("results/", "recording.rrd", "summary.json", *PLOT_FILES.values())
    written = [n for n in outputs if (out / n.rstrip("/")).exists()]
    print(f"  outputs in {out}/: {' '.join(written)}")
    if s["interrupted"]:
        print(f"  stopped at sample stamp {s['last_sample_stamp_ns']} (t = {s['last_sample_t_s']:.4f} s)")
    json.dumps(s)  # summary is JSON-safe
    return (130 if s["interrupted"] else 0), s


def result_lines(s: dict[str, Any]) -> list[str]:
    """What a replay's summary says for the terminal (``orbiter replay``, ``orbiter report``): wobble, contacts per
    family, the lift-off, the model-vs-measured RMS and the first crank orders of z_o."""
    lines: list[str] = []
    w = s.get("wobble") or {}
    if w.get("max_tilt_rad") is not None:
        lines.append(f"  max tilt {w['max_tilt_rad'] * 1e3:.4f} mrad, z_o in [{w['z_o_min_m'] * 1e6:.2f}, "
                     f"{w['z_o_max_m'] * 1e6:.2f}] um over {w['complete_revolutions']} complete revolutions")
    changes = s.get("contact_changes") or {}
    for fam, c in (s.get("contacts") or {}).items():
        if c["duty"] > 0:
            ch = changes.get(fam) or {}
            first = ("  in contact from the start" if ch.get("in_contact_at_start") else
                     f"  first at {ch['first_onset']['t_s']:.4f} s" if ch.get("first_onset") else "")
            lines.append(f"  contact {fam:10s} duty {c['duty'] * 100:5.1f} %  events {c['events']:5d}  "
                         f"peak {c['peak_force_N']:9.1f} N{first}")
    lo = s.get("lift_off")
    mlo = (s.get("measured_crank_case") or {}).get("lift_off")
    if lo:
        fz = f", F_z {lo['F_z_N'] / 1e3:.2f} kN" if lo.get("F_z_N") is not None else ""
        by = f"; by the probes at t = {mlo['t_s']:.4f} s ({mlo['shaft_speed_hz']:.2f} Hz)" if mlo else ""
        lines.append(f"  lift-off: off the crank case for good at t = {lo['t_s']:.4f} s (revolution "
                     f"{lo['revolution']:.2f}, shaft {lo['shaft_speed_hz']:.2f} Hz{fz}){by}")
    elif mlo:
        lines.append(f"  lift-off by the probes at t = {mlo['t_s']:.4f} s ({mlo['shaft_speed_hz']:.2f} Hz); the "
                     "model does not lift off the crank case")
    mvm = s.get("model_vs_measured")
    if mvm:
        lines.append("  model - measured RMS: " + ", ".join(
            f"{k.rsplit('_', 1)[0]} {mvm[k]['rms'] * (1e6 if k == 'z_o_m' else 1e3):.3f} "
            f"{'um' if k == 'z_o_m' else 'mrad'}" for k in ("z_o_m", "theta_x_rad", "theta_y_rad") if k in mvm))
    od = s.get("orders")
    if od:
        meas = od["measured"]
        amp = od["model"]["z_o_m"]["amplitude"]
        cells = [f"{k} {amp[i] * 1e6:.2f}" + (f"/{meas['z_o_m']['amplitude'][i] * 1e6:.2f}" if meas else "")
                 for i, k in enumerate(od["orders"][:4])]
        n = od["revolutions"]  # windows of one crank turn from a sample, not crank wraps (the wobble's revolutions)
        windows = "the one window" if n == 1 else f"the average of {n} windows"
        lines.append(f"  z_o by crank order ({'model/measured, ' if meas else ''}um, {windows} of one crank turn): "
                     + ", ".join(cells) + (", ..." if len(od["orders"]) > 4 else ""))
    return lines


RUNS_COLUMNS_FIXED = ("bag", "run", "samples", "duration_s", "max_tilt_rad", "z_o_min_m", "z_o_max_m",
                      "rms_z_o_m", "rms_theta_x_rad", "rms_theta_y_rad", "lift_off_t_s", "lift_off_shaft_speed_hz",
                      "lift_off_F_z_N", "lift_off_measured_t_s")
"""runs.csv's first columns (``run``: the bag's name, with the swept value; with --sweep the swept fields' columns
follow it); then the first crank order's amplitude of z_o, theta_x, theta_y (model, then measured: ``order1_...``,
``order1_measured_...``), duty (0-1), events and peak_force_N of each contact family, then error."""


def runs_row(bag: Path, s: dict[str, Any]) -> dict[str, object]:
    """One bag's row of ``runs.csv`` from its replay summary (SI units; empty where the summary has no value)."""
    w = s.get("wobble") or {}
    mvm = s.get("model_vs_measured") or {}
    row: dict[str, object] = {"bag": str(bag), "samples": s["samples"], "duration_s": s["duration_s"],
                              "max_tilt_rad": w.get("max_tilt_rad"), "z_o_min_m": w.get("z_o_min_m"),
                              "z_o_max_m": w.get("z_o_max_m")}
    for k in ("z_o_m", "theta_x_rad", "theta_y_rad"):
        row[f"rms_{k}"] = (mvm.get(k) or {}).get("rms")
    lo = s.get("lift_off") or {}
    row["lift_off_t_s"], row["lift_off_shaft_speed_hz"], row["lift_off_F_z_N"] = (
        lo.get("t_s"), lo.get("shaft_speed_hz"), lo.get("F_z_N"))
    row["lift_off_measured_t_s"] = ((s.get("measured_crank_case") or {}).get("lift_off") or {}).get("t_s")
    od = s.get("orders") or {}
    for src, pre in (("model", "order1_"), ("measured", "order1_measured_")):  # the first crank order's amplitude
        for k in ("z_o_m", "theta_x_rad", "theta_y_rad"):
            row[pre + k] = ((od.get(src) or {}).get(k) or {"amplitude": [None]})["amplitude"][0]
    for fam, c in (s.get("contacts") or {}).items():
        row[f"duty_{fam}"], row[f"events_{fam}"], row[f"peak_force_N_{fam}"] = (c["duty"], c["events"],
                                                                                c["peak_force_N"])
    if s["interrupted"]:
        row["error"] = f"interrupted by {s['stopped_by']}"
    return row


def runs_table(rows: list[dict[str, object]]) -> str:
    """The comparison for the terminal: per bag, max tilt (mrad), z_o range (um), the tip and thrust duty (%), the
    model-vs-measured tilt RMS (mrad, the larger of theta_x and theta_y) and the lift-off from the crank case (s);
    "-" where a value is missing."""
    def val(r: dict[str, object], k: str) -> float | None:
        v = r.get(k)
        return float(v) if isinstance(v, (int, float)) else None

    def cell(v: float | None, scale: float, width: int, prec: int) -> str:
        return f"{v * scale:{width}.{prec}f}" if v is not None else f"{'-':>{width}s}"

    from orbiter_ros.report import run_label

    width = max(len(run_label(r)) for r in rows)
    head = "run" if any(run_label(r) != Path(str(r["bag"])).name for r in rows) else "bag"
    lines = [f"{head:{width}s}  max tilt [mrad]  z_o range [um]  tip duty [%]  thrust duty [%]  tilt RMS err [mrad]"
             "  lift-off [s]"]
    for r in rows:
        name = run_label(r)
        if "samples" not in r:
            lines.append(f"{name:{width}s}  error: {r.get('error')}")
            continue
        lo, hi = val(r, "z_o_min_m"), val(r, "z_o_max_m")
        ex, ey = val(r, "rms_theta_x_rad"), val(r, "rms_theta_y_rad")
        z_range = hi - lo if lo is not None and hi is not None else None
        tilt_err = max(ex, ey) if ex is not None and ey is not None else None
        lines.append(f"{name:{width}s}  {cell(val(r, 'max_tilt_rad'), 1e3, 15, 4)}  {cell(z_range, 1e6, 14, 2)}  "
                     f"{cell(val(r, 'duty_tip'), 100, 12, 1)}  {cell(val(r, 'duty_thrust'), 100, 15, 1)}  "
                     f"{cell(tilt_err, 1e3, 19, 4)}  {cell(val(r, 'lift_off_t_s'), 1, 12, 4)}"
                     + (f"  ({r['error']})" if r.get("error") else ""))
    return "\n".join(lines)


def write_runs_csv(path: Path, rows: list[dict[str, object]], lead: Sequence[str] = ()) -> None:
    """``runs.csv``: one row per run, the columns of every row (:data:`RUNS_COLUMNS_FIXED` first, ``lead``, e.g.
    the swept field, after ``bag`` and ``run``)."""
    import csv

    cols = list(RUNS_COLUMNS_FIXED)
    cols[2:2] = lead
    for r in rows:
        cols += [k for k in r if k not in cols and k != "error"]
    cols.append("error")
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        wr = csv.DictWriter(f, fieldnames=cols, restval="")
        wr.writeheader()
        for r in rows:
            wr.writerow({k: ("" if v is None else v) for k, v in r.items()})
