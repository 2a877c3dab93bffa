"""``orbiter modes``: natural frequencies and mode shapes of an orbiter design (paper §4.1)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, design_of
from orbiter_ros.model.design import Design
from orbiter_ros.model.eom import COORDINATES, Modes, modes

MODE_SHAPE_UNITS = ("kg^-1/2", "m^-1 kg^-1/2", "m^-1 kg^-1/2")
"""The units of a mass-normalised mode shape's components (``z_o``, ``theta_x``, ``theta_y``): ``phi^T M phi = 1``
with ``M`` in kg (``z_o``, m) and kg m^2 (the tilts, rad)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "modes", help=command_help("modes"),
        description="Undamped natural frequencies of the orbiter on its backchamber seals, from "
        "K phi = omega^2 M phi (paper eq. 7, corrected), with mass-normalised mode shapes (phi^T M phi = 1) in the "
        "coordinates (z_o, theta_x, theta_y; SI: m, rad), hence in kg^-1/2 for z_o and m^-1 kg^-1/2 for the tilts, "
        "and modal damping ratios.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  orbiter modes\n  orbiter modes --config my_design.yaml --json | jq .frequencies_hz",
    )
    add_config_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object (SI units) instead of a table")
    p.set_defaults(func=run)


def modes_report(d: Design, md: Modes) -> dict[str, Any]:
    """The JSON-able report of ``orbiter modes --json``."""
    mp = d.mass
    return {
        "design": d.name,
        "design_overrides": list(d.overrides),
        "coordinates": list(COORDINATES),
        "frequencies_hz": md.frequencies_hz.tolist(),
        "mode_shapes": md.mode_shapes.tolist(),
        "mode_shape_units": list(MODE_SHAPE_UNITS),
        "damping_ratios": md.damping_ratios.tolist(),
        "mass_matrix": md.M.tolist(),
        "damping_matrix": md.C.tolist(),
        "stiffness_matrix": md.K.tolist(),
        "parameters": {
            "m_kg": mp.m_kg, "e_cx_m": mp.e_cx_m, "e_cy_m": mp.e_cy_m, "e_cz_m": mp.e_cz_m,
            "I_xx_kgm2": mp.I_xx_kgm2, "I_yy_kgm2": mp.I_yy_kgm2, "I_xy_kgm2": mp.I_xy_kgm2,
            "mass_properties_source": mp.source,
            "seals": [{"r_m": s.r_m, "k_N_per_m2": s.k_N_per_m2, "c_Ns_per_m2": s.c_Ns_per_m2} for s in d.seals],
        },
    }


def run(args: argparse.Namespace) -> int:
    d = design_of(args)
    md = modes(d)
    if args.json:
        print(json.dumps(modes_report(d, md), indent=2))
        return 0
    mp = d.mass
    print(f"design: {d.name}  ({d.source}){d.with_overrides}")
    print(f"orbiter: m = {mp.m_kg:.4f} kg, CG = ({mp.e_cx_m * 1e3:.3f}, {mp.e_cy_m * 1e3:.3f}, "
          f"{mp.e_cz_m * 1e3:.3f}) mm, I_xx = {mp.I_xx_kgm2:.4e}, I_yy = {mp.I_yy_kgm2:.4e}, "
          f"I_xy = {mp.I_xy_kgm2:.4e} kg m^2 (about O_o; {mp.source})")
    print()
    heads = [f"{c} [{u}]" for c, u in zip(("z_o", "theta_x", "theta_y"), MODE_SHAPE_UNITS, strict=True)]
    print(f"{'mode':>4}  {'f [Hz]':>9}  {'zeta':>7}   {heads[0]:>14} {heads[1]:>22} {heads[2]:>22}")
    for j in range(3):
        ph = md.mode_shapes[:, j]
        print(f"{j + 1:>4}  {md.frequencies_hz[j]:9.2f}  {md.damping_ratios[j]:7.4f}   "
              f"{ph[0]:14.4e} {ph[1]:22.4e} {ph[2]:22.4e}")
    print()
    print("mode shapes are mass-normalised (phi^T M phi = 1 with M in kg and kg m^2), hence their units; "
          "paper's case study: 192.02, 201.04, 265.68 Hz")
    return 0
