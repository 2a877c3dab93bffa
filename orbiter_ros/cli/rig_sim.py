"""``orbiter rig-sim``: write a SYNTHETIC rig bag following the topic contract (docs/rig.md)."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from orbiter_ros import __version__, contract
from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, compiles, output_dir
from orbiter_ros.errors import InputDataError

if TYPE_CHECKING:  # the simulator (CoolProp, ~2.5 s to import) loads only when rig-sim runs
    from orbiter_ros.model.rig import RigRun, Scenario

GENERATOR = "orbiter_ros rig-sim"
BUNDLED = ("steady-high-load-a", "steady-high-load-b", "startup")

EPILOG = """\
examples:
  orbiter rig-sim --scenario steady-high-load-a --out /tmp/a            # MCAP bag directory /tmp/a
  orbiter rig-sim --scenario startup --duration 1.5 --seed 7 --format sqlite3 --out /tmp/s
  orbiter rig-sim --scenario steady-high-load-b --chamber-pressures --out /tmp/b
  orbiter rig-sim --all --out-dir bags --force                          # regenerate the bundled bags (make bags)

The data are SYNTHETIC (a simulated rig): the bag's metadata (custom_data) and the sidecar JSON say
so. Topics (all sensor_msgs/msg/JointState at 1080 Hz, one header stamp per sample): /rig/crank
(rad, rad/s), /rig/pressures (Pa abs), /rig/probes (m), optionally /rig/chamber_pressures (Pa abs).
Scenarios and every rig effect: config/scenarios.yaml, docs/rig.md.
"""


PRELOAD = ("orbiter_ros.kernels",)
"""Imported by ``orbiter`` with SIGINT held, before the command runs (numba: a Ctrl-C inside it is one line)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "rig-sim", aliases=["rig_sim"], help=command_help("rig_sim"),
        description="Simulate the instrumented test rig (quasi-static compression over the scroll geometry, "
        "CoolProp saturation states, backchamber feed, the orbiter model integrated with a fine step, "
        "transducer and probe effects) and write a rosbag2 bag following the rig topic contract.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    p.add_argument("--scenario", metavar="NAME", help="scenario name in the scenarios file "
                   f"(bundled: {', '.join(BUNDLED)})")
    p.add_argument("--all", action="store_true", help="write every scenario of the file into --out-dir "
                   "(<name>/ bag + <name>.json sidecar each)")
    p.add_argument("--duration", type=float, metavar="S", help="duration in s (default: the scenario's)")
    p.add_argument("--seed", type=int, metavar="N", help="random seed of the sensor noise (default: the scenario's)")
    p.add_argument("--format", choices=("mcap", "sqlite3"), default="mcap", help="storage format (default mcap)")
    p.add_argument("--chamber-pressures", action="store_true",
                   help="also write /rig/chamber_pressures (every chamber's true pressure, Pa)")
    p.add_argument("--out", metavar="BAG", help="output bag directory (must not exist, unless --force)")
    p.add_argument("--out-dir", metavar="DIR", default="bags", help="output directory for --all (default bags/)")
    p.add_argument("--force", action="store_true", help="replace an existing output bag directory")
    p.add_argument("--scenarios", metavar="FILE", default=None,
                   help="scenarios YAML (default: the bundled config/scenarios.yaml)")
    add_config_arg(p)
    p.set_defaults(func=compiles(run))


def sidecar(run: RigRun, storage: str, chamber_pressures: bool) -> dict[str, Any]:
    """The sidecar JSON of a bag: what produced it (no wall-clock time: the bytes are reproducible)."""
    from importlib.metadata import version

    s = run.scenario
    return {
        "synthetic": True,
        "note": "SYNTHETIC rig data from the orbiter_ros rig simulator, not measurements",
        "scenario": s.name,
        "description": s.description,
        "seed": int(run.extra["seed"]),
        "generator": GENERATOR,
        "generator_version": __version__,
        "rosbags_version": version("rosbags"),
        "design": run.design.name,
        **({"design_overrides": list(run.design.overrides)} if run.design.overrides else {}),
        "fluid": s.fluid,
        "duration_s": float(run.t_s[-1]),
        "sample_rate_hz": contract.SAMPLE_RATE_HZ,
        "samples": len(run.t_s),
        "storage": storage,
        "topics": [contract.CRANK_TOPIC, contract.PRESSURES_TOPIC, contract.PROBES_TOPIC]
        + ([contract.CHAMBER_PRESSURES_TOPIC] if chamber_pressures else []),
        "motion_source": run.motion_source,
        "operating_point": {"T_evap_K": s.T_evap_K, "T_cond_K": s.T_cond_K, "superheat_K": s.superheat_K,
                            "p_suc_pa": run.extra["p_suc_steady_pa"], "p_dis_pa": run.extra["p_dis_steady_pa"]},
        "regenerate": f"orbiter rig-sim --scenario {s.name} --seed {int(run.extra['seed'])} "
        f"--duration {s.duration_s:g} --format {storage}" + (" --chamber-pressures" if chamber_pressures else "")
        + "".join(f" --set {shlex.quote(o)}" for o in run.design.overrides) + " --out BAG",
    }


def write_rig_bag(run: RigRun, out: Path, storage: str = "mcap", chamber_pressures: bool = False) -> None:
    """Write a simulated run as a rig bag (contract topics, sample-major order, deterministic)."""
    from orbiter_ros.adapters.bag import BagWriter

    cd = {"synthetic": "true", "generator": GENERATOR, "generator_version": __version__,
          "scenario": run.scenario.name, "seed": str(run.extra["seed"]),
          "sample_rate_hz": f"{contract.SAMPLE_RATE_HZ:g}", "design": run.design.name}
    specs = {s.name: s for s in contract.rig_topics(run.design, run.chamber_names)}
    with BagWriter(out, storage, custom_data=cd) as w:
        sc = specs[contract.CRANK_TOPIC]
        sp = specs[contract.PRESSURES_TOPIC]
        sq = specs[contract.PROBES_TOPIC]
        hs = [w.add_joint_state_topic(sc.name, sc.frame_id, sc.channels, with_velocity=True),
              w.add_joint_state_topic(sp.name, sp.frame_id, sp.channels),
              w.add_joint_state_topic(sq.name, sq.frame_id, sq.channels)]
        pos: list[Any] = [run.crank_rad[:, None], run.pressures_pa, run.probes_m]
        vel: list[Any] = [run.omega_rad_s[:, None], None, None]
        if chamber_pressures:
            sx = specs[contract.CHAMBER_PRESSURES_TOPIC]
            hs.append(w.add_joint_state_topic(sx.name, sx.frame_id, sx.channels))
            pos.append(np.column_stack([run.chamber_p_pa, run.p_bc_pa]))
            vel.append(None)
        w.write_interleaved(hs, run.stamp_ns, pos, vel)


def _prepare(out: Path, force: bool) -> None:
    if out.exists():
        if not force:
            raise InputDataError(f"{out}: exists already; use --force to replace it")
        if not (out / "metadata.yaml").exists() and any(out.iterdir()):
            raise InputDataError(f"{out}: exists and is not a rosbag2 directory; not removing it")
        shutil.rmtree(out)


def generate(s: Scenario, out: Path, *, duration: float | None, seed: int | None, storage: str,
             chamber_pressures: bool, config: str | None, force: bool, write_sidecar: bool,
             overrides: tuple[str, ...] = ()) -> RigRun:
    """Simulate one scenario and write its bag (and sidecar ``<out>.json`` if asked)."""
    from orbiter_ros.model.design import load_design

    # --set overrides the design of --config (default: the bundled reference design, as the scenarios' own)
    design = load_design(config, overrides) if config or overrides else None
    _prepare(out, force)
    t0 = time.perf_counter()
    from tqdm import tqdm

    from orbiter_ros.model.rig import simulate_rig

    # the orbiter model is most of the time (~0.6 s per second of rig data): a bar on a terminal, none in a log
    with tqdm(desc=f"rig-sim {s.name}: orbiter motion", unit="pt", unit_scale=True, leave=False,
              disable=None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        run = simulate_rig(s, design, duration_s=duration, seed=seed, t0_ns=contract.SYNTHETIC_EPOCH_NS,
                           progress=progress)
    run.extra["seed"] = s.seed if seed is None else seed
    t1 = time.perf_counter()
    write_rig_bag(run, out, storage, chamber_pressures)
    t2 = time.perf_counter()
    if write_sidecar:
        sc = sidecar(run, storage, chamber_pressures)
        if duration is not None:
            sc["regenerate"] = sc["regenerate"].replace(f"--duration {s.duration_s:g}", f"--duration {duration:g}")
        (out.parent / (out.name + ".json")).write_text(json.dumps(sc, indent=2) + "\n", encoding="utf-8")
    size = sum(f.stat().st_size for f in out.iterdir())
    print(f"{out}: scenario {s.name}, {len(run.t_s)} samples, {run.t_s[-1]:.3f} s, {size / 1e6:.2f} MB "
          f"({storage}); simulate {t1 - t0:.1f} s, write {t2 - t1:.1f} s; SYNTHETIC; motion: {run.motion_source}")
    return run


def run(args: argparse.Namespace) -> int:
    from orbiter_ros.model.rig import load_scenarios

    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise InputDataError(f"--duration must be > 0 s, got {args.duration}")
    if args.seed is not None and args.seed < 0:
        raise InputDataError(f"--seed must be a non-negative integer, got {args.seed}")
    sc = load_scenarios(args.scenarios)
    if args.all:
        outdir = output_dir(Path(args.out_dir), "--out-dir")
        for name, s in sc.items():
            generate(s, outdir / name, duration=args.duration, seed=args.seed, storage=args.format,
                     chamber_pressures=args.chamber_pressures, config=args.config, force=args.force,
                     write_sidecar=True, overrides=tuple(args.overrides))
        return 0
    if not args.scenario:
        raise InputDataError(f"give --scenario NAME (one of {', '.join(sc)}) or --all")
    if args.scenario not in sc:
        raise InputDataError(f"unknown scenario {args.scenario!r}; known: {', '.join(sc)}")
    if not args.out:
        raise InputDataError("give --out BAG (the bag directory to write)")
    out = output_dir(Path(args.out), "--out")
    generate(sc[args.scenario], out, duration=args.duration, seed=args.seed, storage=args.format,
             chamber_pressures=args.chamber_pressures, config=args.config, force=args.force, write_sidecar=True,
             overrides=tuple(args.overrides))
    return 0
