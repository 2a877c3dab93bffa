"""``orbiter simulate``: forced response of the orbiter with its contact constraints (paper §4.2, Fig. 7)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, compiles, design_of, output_file
from orbiter_ros.errors import InputDataError, not_text
from orbiter_ros.model.constraints import FAMILIES
from orbiter_ros.model.design import Design
from orbiter_ros.model.solver import PAPER_SCHEME_WARNING, SCHEMES, BatchResult, OrbiterSolver

LOAD_COLUMNS = ("crank_rad", "Fz_N", "Mx_Nm", "My_Nm")
OUT_COLUMNS = ("t_s", "crank_rad", "z_m", "theta_x_rad", "theta_y_rad", "z_dot_m_s", "theta_x_dot_rad_s",
               "theta_y_dot_rad_s", *(f"lambda_{f}_N" for f in FAMILIES))


PRELOAD = ("orbiter_ros.kernels",)
"""Imported by ``orbiter`` with SIGINT held, before the command runs (numba: a Ctrl-C inside it is one line)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "simulate", help=command_help("simulate"),
        description="Integrate the orbiter's axial motion (z_o [m], theta_x, theta_y [rad]) with the eight "
        "contact families (constrained Newmark, paper eq. 17) under a one-revolution load table repeated "
        "periodically at the design shaft speed. Loads CSV columns: crank_rad, Fz_N, Mx_Nm, My_Nm (about "
        "O_o, + towards the fixed scroll), as written by `orbiter loads`; without --loads a synthetic "
        "representative load is used (a few hundred N upward, tilting moments of a few N m rotating "
        "with the crank).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  orbiter loads --synthetic --out out/loads.csv\n"
        "  orbiter simulate --loads out/loads.csv --revs 5 --out out/result.csv --plot out/wobble.png\n"
        "  orbiter simulate --scheme paper --revs 2          # the printed scheme, for comparison",
    )
    add_config_arg(p)
    p.add_argument("--loads", metavar="CSV", help="one revolution of loads: crank_rad, Fz_N, Mx_Nm, My_Nm")
    p.add_argument("--revs", type=int, default=3, help="revolutions to simulate (default 3)")
    p.add_argument("--speed-hz", type=float, default=None, help="shaft speed (Hz); default: the design's")
    p.add_argument("--scheme", choices=SCHEMES, default=None, help="time-integration scheme (default: design's)")
    p.add_argument("--out", metavar="CSV", help="write the state and contact forces per sample")
    p.add_argument("--plot", metavar="PNG", help="wobble plot (paper Fig. 7 analogue) of the last revolution")
    p.set_defaults(func=compiles(run))


def synthetic_loads(d: Design, n: int = 360) -> dict[str, NDArray[np.float64]]:
    """A representative one-revolution load table (N, N m) for tests and demos (not a gas-load model)."""
    th = 2 * math.pi * np.arange(n) / n
    fz = 300.0 + 60.0 * np.cos(2 * th) + 40.0 * np.sin(th)
    m = 2.5 + 0.8 * np.sin(2 * th)
    return {"crank_rad": th, "Fz_N": fz, "Mx_Nm": m * np.cos(th + 0.4), "My_Nm": m * np.sin(th + 0.4)}


def read_loads_csv(path: str) -> dict[str, NDArray[np.float64]]:
    """Read and validate a one-revolution load table; errors name the column and row."""
    try:
        text = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as e:
        raise InputDataError(f"{path}: cannot read loads file: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise InputDataError(f"{path}: cannot read loads file: {not_text(e)}") from None
    if len(text) < 3:
        raise InputDataError(f"{path}: needs a header and at least 2 rows")
    header = [h.strip() for h in text[0].split(",")]
    missing = [c for c in LOAD_COLUMNS if c not in header]
    if missing:
        raise InputDataError(f"{path}: missing column {missing[0]!r} (need {', '.join(LOAD_COLUMNS)})")
    idx = [header.index(c) for c in LOAD_COLUMNS]
    rows = []
    for i, line in enumerate(text[1:], start=2):
        if not line.strip():
            continue
        parts = line.split(",")
        vals = []
        for c, j in zip(LOAD_COLUMNS, idx, strict=True):
            try:
                v = float(parts[j])
            except (ValueError, IndexError):
                raise InputDataError(f"{path}: row {i}, column {c!r}: not a number") from None
            if not math.isfinite(v):
                raise InputDataError(f"{path}: row {i}, column {c!r}: non-finite value {v}")
            vals.append(v)
        rows.append(vals)
    data = np.array(rows)
    th = data[:, 0]
    if np.any(np.diff(th) <= 0) or th[0] < 0 or th[-1] >= 2 * math.pi:
        raise InputDataError(f"{path}: column 'crank_rad' must increase strictly within [0, 2π) (one revolution)")
    return {c: data[:, k] for k, c in enumerate(LOAD_COLUMNS)}


def run_periodic(d: Design, loads: dict[str, NDArray[np.float64]], revs: int, speed_hz: float,
                 scheme: str | None = None) -> BatchResult:
    """Repeat the table ``revs`` times at constant speed; returns the solver output per sample."""
    w = 2 * math.pi * speed_hz
    th1 = loads["crank_rad"]
    n = th1.size
    k = np.arange(revs * n)
    th = np.tile(th1, revs)
    t = (2 * math.pi * (k // n) + th) / w
    L = np.tile(np.column_stack([loads["Fz_N"], loads["Mx_Nm"], loads["My_Nm"]]), (revs, 1))
    s = OrbiterSolver(d, scheme=scheme)
    s.reset(0.0, 0.0, w)
    keep = t > 0
    return s.advance_many(t[keep], th[keep], np.full(int(keep.sum()), w), L[keep])


def write_result_csv(path: str, r: BatchResult) -> None:
    """The per-sample CSV of ``orbiter simulate`` (columns :data:`OUT_COLUMNS`)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    data = np.column_stack([r.t_s, r.crank_rad, r.q, r.qd, r.contact_force_N])
    np.savetxt(path, data, delimiter=",", header=",".join(OUT_COLUMNS), comments="", fmt="%.10g")


def plot_wobble(path: str, r: BatchResult, per_rev: int, title: str) -> None:
    """Paper Fig. 7 analogue: tilt trajectory (θx, θy) and tilt magnitude vs crank angle, last revolution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sl = slice(max(0, len(r) - per_rev), len(r))
    tx, ty = r.q[sl, 1] * 1e3, r.q[sl, 2] * 1e3
    th = np.degrees(r.crank_rad[sl])
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    ax[0].plot(ty, tx)
    ax[0].set_xlabel("θy [mrad]")
    ax[0].set_ylabel("θx [mrad]")
    ax[0].set_aspect("equal", "datalim")
    ax[0].set_title("tilt trajectory")
    ax[1].plot(th, np.hypot(tx, ty), ".", ms=2)
    ax[1].set_xlabel("crank angle [deg]")
    ax[1].set_ylabel("tilt magnitude [mrad]")
    ax[1].set_title("wobble")
    for f, name in enumerate(FAMILIES):
        if r.contact_force_N[sl, f].max() > 0:
            ax[2].plot(th, r.contact_force_N[sl, f], ".", ms=2, label=name)
    ax[2].set_xlabel("crank angle [deg]")
    ax[2].set_ylabel("contact force [N]")
    ax[2].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    d = design_of(args)
    if args.revs < 1 or args.revs > 10000:
        raise InputDataError(f"--revs must be in [1, 10000], got {args.revs}")
    speed = args.speed_hz if args.speed_hz is not None else d.shaft_speed_hz
    if not (math.isfinite(speed) and speed > 0):
        raise InputDataError(f"--speed-hz must be > 0, got {speed}")
    out_csv, plot = output_file(args.out, "--out"), output_file(args.plot, "--plot", ".png")
    loads = read_loads_csv(args.loads) if args.loads else synthetic_loads(d)
    r = run_periodic(d, loads, args.revs, speed, args.scheme)
    if (args.scheme or d.solver.scheme) == "paper":
        print(f"orbiter simulate: warning: {PAPER_SCHEME_WARNING}", file=sys.stderr)
    n = loads["crank_rad"].size
    last = slice(max(0, len(r) - n), len(r))
    print(f"design: {d.name}{d.with_overrides}; {args.revs} rev at {speed:g} Hz, {len(r)} samples, "
          f"{int(r.n_substeps.sum())} steps ({args.scheme or d.solver.scheme})")
    print(f"last revolution: z_o {r.q[last, 0].min() * 1e6:.2f} .. {r.q[last, 0].max() * 1e6:.2f} µm, "
          f"max tilt {np.hypot(r.q[last, 1], r.q[last, 2]).max() * 1e3:.4f} mrad")
    print(f"{'family':>11}  {'peak [N]':>9}  {'duty':>6}")
    for f, name in enumerate(FAMILIES):
        print(f"{name:>11}  {r.contact_force_N[last, f].max():9.2f}  {np.mean(r.active_points[last, f] > 0):6.1%}")
    if out_csv:
        write_result_csv(str(out_csv), r)
        print(f"wrote {out_csv}")
    if plot:
        plot_wobble(str(plot), r, n, f"{d.name}: wobble, last of {args.revs} revolutions")
        print(f"wrote {plot}")
    return 0
