"""``orbiter geometry``: chamber areas, centroids and volumes over a revolution; design summary; wrap plot."""

from __future__ import annotations

import argparse
import math

import numpy as np

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, design_of, output_file
from orbiter_ros.errors import InputDataError
from orbiter_ros.model.design import Design
from orbiter_ros.model.geometry import ScrollGeometry, geometry_of

CSV_HEADER = ("crank_rad,chamber,area_m2,centroid_x_m,centroid_y_m,volume_m3,dvolume_dcrank_m3_per_rad,"
              "orbit_x_m,orbit_y_m")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "geometry", help=command_help("geometry"),
        description="Involute scroll geometry (Bell et al. 2014 convention): prints the design summary "
        "(thickness, orbiting radius, compression pairs, discharge angle, displacement, built-in volume "
        "ratio) and writes one CSV row per (crank angle, chamber present) in the fixed-scroll frame "
        "(m, m^2, m^3, rad). Crank angle 0: the suction chambers s1/s2 have just closed into "
        "c1.1/c2.1 and start to open again; theta increases with the shaft rotation (docs/model.md).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  orbiter geometry\n  orbiter geometry --step-deg 0.5 --out chambers.csv --plot wraps.png",
    )
    add_config_arg(p)
    p.add_argument("--step-deg", type=float, default=1.0, metavar="DEG", help="crank-angle step (deg, default 1)")
    p.add_argument("--out", metavar="CSV", help="write the per-chamber table here")
    p.add_argument("--plot", metavar="PNG", help="plot both wraps and the chambers at four crank angles")
    p.set_defaults(func=run)


def summary(d: Design, g: ScrollGeometry) -> list[str]:
    """Design summary lines (SI units, with cm^3 and degrees for reading)."""
    w = d.wrap
    return [
        f"design: {d.name}  ({d.source}){d.with_overrides}",
        f"wrap: r_b = {w.r_b_m * 1e3:.4g} mm, t = {w.thickness_m * 1e3:.4g} mm, r_o = {w.r_o_m * 1e3:.4g} mm, "
        f"h = {w.height_m * 1e3:.4g} mm; phi_i0 = {w.phi_i0_rad:g}, phi_is = {w.phi_is_rad:g}, "
        f"phi_ie = {w.phi_ie_rad:g}, phi_o0 = {w.phi_o0_rad:g}, phi_os = {w.phi_os_rad:g} rad",
        f"compression pairs: N_c,max = {g.n_c_max} (N_c,max - 1 after the discharge angle)",
        f"discharge angle: theta_d = {g.discharge_angle_rad:.6f} rad ({math.degrees(g.discharge_angle_rad):.3f} deg)",
        f"displacement: V_disp = {g.displacement_m3:.6e} m^3 ({g.displacement_m3 * 1e6:.3f} cm^3)",
        f"built-in volume ratio: {g.volume_ratio:.6f}",
        f"chambers: {', '.join(g.names)} (d1, d2: area 0 in this discharge geometry; docs/model.md)",
    ]


def plot_wraps(d: Design, g: ScrollGeometry, path: str) -> None:
    """Both wraps and the chambers at four crank angles (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 11))
    cmap = plt.get_cmap("tab20")
    for ax, deg in zip(axes.ravel(), (0.0, 90.0, 180.0, 270.0), strict=True):
        th = math.radians(deg)
        cs = g.chambers([th])
        for k, (name, poly) in enumerate(g.chamber_outlines(th).items()):
            i = cs.column(name)
            if cs.area_m2[0, i] <= 0:
                continue
            ax.fill(poly[:, 0] * 1e3, poly[:, 1] * 1e3, color=cmap(k % 20), alpha=0.6, lw=0)
            ax.annotate(name, (cs.centroid_x_m[0, i] * 1e3, cs.centroid_y_m[0, i] * 1e3), fontsize=7, ha="center")
        wl = g.wrap_polylines(th)
        ax.fill(wl["fixed"][:, 0] * 1e3, wl["fixed"][:, 1] * 1e3, color="0.35", label="fixed wrap")
        ax.fill(wl["orbiting"][:, 0] * 1e3, wl["orbiting"][:, 1] * 1e3, color="tab:blue", label="orbiting wrap")
        for t in d.instrumentation.transducers:
            ax.plot(t.x_m * 1e3, t.y_m * 1e3, "r^", ms=6)
            ax.annotate(t.name, (t.x_m * 1e3, t.y_m * 1e3), fontsize=7, color="r")
        ax.set_aspect("equal")
        ax.set_title(f"crank angle {deg:.0f} deg")
        ax.set_xlabel("x [mm] (fixed frame)")
        ax.set_ylabel("y [mm]")
    axes[0, 0].legend(loc="lower left", fontsize=7)
    fig.suptitle(f"{d.name}: wraps and chambers (red: pressure transducers)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    d = design_of(args)
    g = geometry_of(d)
    if not (math.isfinite(args.step_deg) and 0 < args.step_deg <= 90):
        raise InputDataError(f"--step-deg must be in (0, 90] deg, got {args.step_deg}")
    out_csv, plot = output_file(args.out, "--out"), output_file(args.plot, "--plot", ".png")
    for line in summary(d, g):
        print(line)
    if out_csv:
        th = np.arange(0.0, 2 * math.pi - 1e-12, math.radians(args.step_deg))
        cs = g.chambers(th)
        with open(out_csv, "w", encoding="utf-8") as f:
            f.write(CSV_HEADER + "\n")
            for r in range(th.size):
                for i, name in enumerate(cs.names):
                    if cs.area_m2[r, i] <= 0:
                        continue
                    f.write(f"{th[r]:.9g},{name},{cs.area_m2[r, i]:.9g},{cs.centroid_x_m[r, i]:.9g},"
                            f"{cs.centroid_y_m[r, i]:.9g},{cs.volume_m3[r, i]:.9g},"
                            f"{cs.dvolume_dcrank_m3_per_rad[r, i]:.9g},{cs.orbit_x_m[r]:.9g},{cs.orbit_y_m[r]:.9g}\n")
        print(f"wrote {out_csv} ({th.size} crank angles)")
    if plot:
        plot_wraps(d, g, str(plot))
        print(f"wrote {plot}")
    return 0
