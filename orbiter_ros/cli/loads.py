"""``orbiter loads``: the forcing functions F_z, M_x, M_y (and in-plane terms) from a pressure CSV (paper Fig. 6)."""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, compiles, design_of, output_file
from orbiter_ros.errors import InputDataError, not_text
from orbiter_ros.model.design import Design
from orbiter_ros.model.loads import COLUMNS, CONTRIBUTIONS, LoadModel, LoadSet, synthetic_chamber_pressures

MAIN_COLUMNS = ("Fz_N", "Mx_Nm", "My_Nm", "Fr_N", "Ft_N", "Mz_Nm")


PRELOAD = ("orbiter_ros.kernels",)
"""Imported by ``orbiter`` with SIGINT held, before the command runs (numba: a Ctrl-C inside it is one line)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "loads", help=command_help("loads"),
        description="Gas loads on the orbiting scroll (docs/model.md). Input CSV columns: crank_rad, "
        "p_backchamber_pa and either p_<chamber>_pa (chambers: s1, s2, c1.k, c2.k, dd, ddd, d1, d2, sa; "
        "missing side-2 columns are taken from side 1) or p_<transducer>_pa (transducer names and positions "
        "from the design's instrumentation; the file is taken as one steady, periodic record: a chamber no "
        "transducer sees gets the pressure at its age on the curve of all rows; for a start-up or other "
        "transient record replay a bag, `orbiter replay`, which reconstructs sample by sample). Pressures "
        "absolute, Pa. Output CSV: crank_rad, Fz_N, Mx_Nm, "
        "My_Nm (the forcing of the equations of motion, about O_o, +z towards the fixed scroll), Fr_N, Ft_N, "
        "Mz_Nm (gas force on the orbiting wrap flanks: radial outwards, tangential along the orbiting "
        "motion, spin moment), then <contribution>_<column> for every contribution.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
        "  orbiter loads --synthetic --plot loads.png\n"
        "  orbiter loads --synthetic --write-pressures p.csv && orbiter loads --pressures p.csv --out loads.csv\n"
        "  orbiter loads --config my.yaml --pressures rig_transducers.csv --out loads.csv --plot loads.png",
    )
    add_config_arg(p)
    p.add_argument("--pressures", metavar="CSV", help="pressure samples (see above)")
    p.add_argument("--synthetic", action="store_true",
                   help="use one revolution of a polytropic compression instead of --pressures")
    p.add_argument("--p-suction", type=float, default=1.0e6, metavar="PA",
                   help="synthetic suction pressure (Pa; default 1e6)")
    p.add_argument("--p-discharge", type=float, default=3.0e6, metavar="PA",
                   help="synthetic discharge pressure (Pa; default 3e6)")
    p.add_argument("--p-backchamber", type=float, default=None, metavar="PA",
                   help="synthetic backchamber pressure (Pa; default sqrt(p_suction p_discharge))")
    p.add_argument("--n-polytropic", type=float, default=1.1, metavar="N",
                   help="synthetic polytropic index (default 1.1)")
    p.add_argument("--step-deg", type=float, default=1.0, metavar="DEG", help="synthetic crank step (deg; default 1)")
    p.add_argument("--write-pressures", metavar="CSV", help="write the synthetic pressure CSV here")
    p.add_argument("--out", metavar="CSV", help="write the loads here")
    p.add_argument("--plot", metavar="PNG", help="plot Fz, Mx, My, Fr, Ft over crank angle (paper Fig. 6 analogue)")
    p.set_defaults(func=compiles(run))


def read_pressure_csv(path: str) -> dict[str, np.ndarray]:
    """Columns of a pressure CSV as float arrays; non-numbers -> InputDataError naming column and row."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return _pressure_columns(path, csv.reader(f))
    except OSError as e:
        raise InputDataError(f"{path}: cannot read pressure file: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise InputDataError(f"{path}: cannot read pressure file: {not_text(e)}") from None


def _pressure_columns(path: str, rd: Any) -> dict[str, np.ndarray]:
    header = next(rd, None)
    if not header:
        raise InputDataError(f"{path}: empty file (expected a header row)")
    header = [h.strip() for h in header]
    cols: list[list[float]] = [[] for _ in header]
    for r, row in enumerate(rd):
        if not row:
            continue
        if len(row) != len(header):
            raise InputDataError(f"{path}: row {r}: {len(row)} fields, header has {len(header)}")
        for c, v in enumerate(row):
            try:
                cols[c].append(float(v))
            except ValueError:
                raise InputDataError(f"{path}: column '{header[c]}', row {r}: not a number ({v!r})") from None
    if not cols or not cols[0]:
        raise InputDataError(f"{path}: no data rows")
    return {h: np.asarray(c) for h, c in zip(header, cols, strict=True)}


def loads_from_columns(lm: LoadModel, cols: dict[str, np.ndarray], source: str = "input") -> LoadSet:
    """Dispatch a column table to the per-chamber or the transducer form."""
    if "crank_rad" not in cols:
        raise InputDataError(f"{source}: missing column 'crank_rad'")
    if "p_backchamber_pa" not in cols:
        raise InputDataError(f"{source}: missing column 'p_backchamber_pa'")
    chambers = set(lm.channels[:-1])
    transducers = {t.name for t in lm.design.instrumentation.transducers}
    pc, pt = {}, {}
    for k, v in cols.items():
        if k in ("crank_rad", "p_backchamber_pa"):
            continue
        if not (k.startswith("p_") and k.endswith("_pa")):
            raise InputDataError(f"{source}: unknown column '{k}' (expected p_<chamber>_pa or p_<transducer>_pa)")
        name = k[2:-3]
        if name in chambers:
            pc[name] = v
        elif name in transducers:
            pt[name] = v
        else:
            tr = ", ".join(sorted(transducers)) or "-"
            raise InputDataError(f"{source}: column '{k}': unknown chamber or transducer '{name}' (chambers: "
                                 f"{', '.join(sorted(chambers))}; transducers: {tr})")
    if pc and pt:
        raise InputDataError(f"{source}: mixes chamber and transducer columns; give one form")
    if pt:
        return lm.from_transducers(cols["crank_rad"], pt, cols["p_backchamber_pa"])
    return lm.from_chamber_pressures(cols["crank_rad"], pc, cols["p_backchamber_pa"])


def synthetic_columns(d: Design, args: argparse.Namespace) -> dict[str, np.ndarray]:
    """One revolution of synthetic per-chamber pressures as CSV columns."""
    for name in ("p_suction", "p_discharge", "n_polytropic", "step_deg"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise InputDataError(f"--{name.replace('_', '-')} must be a positive number, got {v}")
    if args.p_discharge < args.p_suction:
        raise InputDataError(f"--p-discharge must be at least --p-suction ({args.p_suction:g} Pa), got "
                             f"{args.p_discharge:g} Pa (a compressor raises the pressure)")
    if args.p_backchamber is not None and not (math.isfinite(args.p_backchamber) and args.p_backchamber > 0):
        raise InputDataError(f"--p-backchamber must be a positive number (Pa), got {args.p_backchamber}")
    th = np.arange(0.0, 2 * math.pi - 1e-12, math.radians(args.step_deg))
    p = synthetic_chamber_pressures(d, th, args.p_suction, args.p_discharge, args.n_polytropic)
    pb = args.p_backchamber if args.p_backchamber is not None else math.sqrt(args.p_suction * args.p_discharge)
    cols = {"crank_rad": th}
    cols.update({f"p_{k}_pa": v for k, v in p.items()})
    cols["p_backchamber_pa"] = np.full(th.size, pb)
    return cols


def write_csv(path: str, cols: dict[str, np.ndarray]) -> None:
    """Write equal-length columns as CSV."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    names = list(cols)
    data = np.column_stack([cols[n] for n in names])
    with open(path, "w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for row in data:
            f.write(",".join(f"{v:.10g}" for v in row) + "\n")


def output_columns(ls: LoadSet) -> dict[str, np.ndarray]:
    """The output table: main columns then every contribution's columns."""
    out = {"crank_rad": ls.crank_rad}
    tot = ls.total.as_dict()
    out.update({c: tot[c] for c in MAIN_COLUMNS})
    for name in CONTRIBUTIONS:
        comp = ls.contributions[name].as_dict()
        out.update({f"{name}_{c}": comp[c] for c in COLUMNS})
    return out


def plot_loads(ls: LoadSet, title: str, path: str) -> None:
    """Paper Fig. 6 analogue: Fz, Mx, My (and the gas in-plane force) over crank angle."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    deg = np.degrees(np.mod(ls.crank_rad, 2 * math.pi))
    order = np.argsort(deg, kind="stable")
    deg = deg[order]
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    t = ls.total
    axes[0].plot(deg, t.Fz_N[order] / 1e3, "k")
    axes[0].set_ylabel("F_z [kN]")
    axes[1].plot(deg, t.Mx_Nm[order], label="M_x")
    axes[1].plot(deg, t.My_Nm[order], label="M_y")
    axes[1].set_ylabel("moment about O_o [N m]")
    axes[1].legend()
    for name in ("gas_axial", "wrap_tips", "backchamber", "gas_inplane", "hub"):
        axes[2].plot(deg, ls.contributions[name].Fz_N[order] / 1e3, label=name)
    axes[2].set_ylabel("F_z contributions [kN]")
    axes[2].legend(fontsize=7, ncol=3)
    axes[3].plot(deg, t.Fr_N[order], label="F_r (gas, radial)")
    axes[3].plot(deg, t.Ft_N[order], label="F_t (gas, tangential)")
    axes[3].set_ylabel("in-plane gas force [N]")
    axes[3].set_xlabel("crank angle [deg]")
    axes[3].legend()
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"forcing functions: {title}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    d = design_of(args)
    if bool(args.pressures) == bool(args.synthetic):
        raise InputDataError("give exactly one of --pressures FILE or --synthetic")
    out_csv, plot = output_file(args.out, "--out"), output_file(args.plot, "--plot", ".png")
    written = output_file(args.write_pressures, "--write-pressures") if args.synthetic else None
    if args.synthetic:
        cols = synthetic_columns(d, args)
        src = "synthetic"
        if written:
            write_csv(str(written), cols)
            print(f"wrote {written}")
    else:
        cols = read_pressure_csv(args.pressures)
        src = args.pressures
    lm = LoadModel(d)
    ls = loads_from_columns(lm, cols, src)
    t = ls.total
    print(f"design: {d.name}{d.with_overrides}; {ls.crank_rad.size} samples from {src}")
    for c in MAIN_COLUMNS:
        v = getattr(t, c)
        print(f"  {c:6s} mean {np.mean(v):12.5g}  min {np.min(v):12.5g}  max {np.max(v):12.5g}")
    if any(k[2:-3] in lm.transducers.names for k in cols if k.startswith("p_") and k != "p_backchamber_pa"):
        cov = lm.transducers.coverage()
        print(f"chambers no transducer sees: {', '.join(cov['never_seen']) or 'none'}")
        for stage, a0, a1 in cov["uncovered"]:
            print(f"  stage {stage}: crank {math.degrees(a0):.1f}-{math.degrees(a1):.1f} deg interpolated in age")
    if out_csv:
        write_csv(str(out_csv), output_columns(ls))
        print(f"wrote {out_csv}")
    if plot:
        plot_loads(ls, f"{d.name} ({src})", str(plot))
        print(f"wrote {plot}")
    return 0
