"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from orbiter_ros.errors import OrbiterError
from orbiter_ros.paths import check_folder, check_output_file

if TYPE_CHECKING:
    from orbiter_ros.model.design import Design

DEFAULT_BAG = "steady-high-load-a"
"""The bundled bag replayed when none is given."""


def add_config_arg(p: argparse.ArgumentParser) -> None:
    """``--config FILE``: a design YAML, default the bundled reference design; ``--set FIELD=VALUE`` overrides."""
    p.add_argument("--config", metavar="FILE", default=None,
                   help="design file (YAML, SI units); default: the bundled reference design "
                   "config/reference_compressor.yaml")
    p.add_argument("--set", metavar="FIELD=VALUE", action="append", default=[], dest="overrides",
                   help="override one field of the design, SI units, checked as in the file (repeatable): "
                   "e.g. --set contacts.crank_case.clearance_m=40e-6 --set seals[0].stiffness_N_per_m2=8e6 "
                   "(FIELD: the dotted path the design's error messages name)")


def design_of(args: argparse.Namespace) -> Design:
    """The design of ``--config`` with the ``--set`` overrides applied (raises DesignError naming the field)."""
    from orbiter_ros.model.design import load_design

    return load_design(args.config, args.overrides)


def bundled_bags_dir() -> Path:
    """The folder of the bundled rig bags (source tree, then the install share)."""
    for c in (Path(__file__).resolve().parent.parent.parent / "bags",
              Path(sys.prefix) / "share" / "orbiter_ros" / "bags"):
        if c.is_dir():
            return c
    raise OrbiterError("the bundled bags folder was not found (bags/ in the source tree or the install share)")


def default_bag() -> Path:
    """The bundled bag replayed when none is given."""
    p = bundled_bags_dir() / DEFAULT_BAG
    if not (p / "metadata.yaml").is_file():
        raise OrbiterError(f"bundled bag {p} missing: regenerate it with `make bags`")
    return p


def compiles(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """``run`` with numba's compiles of this package's kernels reported on stderr as they start
    (:mod:`orbiter_ros.kernels`): the first run after an install compiles for ~1.5 min."""

    @functools.wraps(run)
    def wrapped(args: argparse.Namespace) -> int:
        from orbiter_ros.kernels import compile_notice, say_on_stderr

        with compile_notice(say_on_stderr):
            return run(args)

    return wrapped


def live_viewer_url(spawn: bool, url: str | None, command: str, going_on: str) -> str | None:
    """``--spawn`` / ``--connect URL``: the URL of the viewer to stream to
    (:func:`~orbiter_ros.adapters.rerun_log.live_viewer`); if none answers, a warning on stderr ending with
    ``going_on`` (what the command does instead) and None. An error if ``url`` is not a Rerun viewer URL."""
    from orbiter_ros.adapters.rerun_log import live_viewer

    got, why = live_viewer(spawn, url)
    if why is not None:
        print(f"orbiter {command}: warning: {why}; {going_on}", file=sys.stderr)
    return got


def output_file(given: str | None, option: str, suffix: str = "") -> Path | None:
    """Check an output file option before any work is done, and create its folder: ``given`` must not be a
    folder. ``suffix``: the one a name without any gets (matplotlib's ``savefig`` adds ``.png``), so the path
    returned is the one written. None if the option was not given."""
    if not given:
        return None
    p = Path(given)
    if suffix and not p.suffix and not p.is_dir():
        p = p.with_name(p.name + suffix)
    return check_output_file(p, f"{option} {given}")


def output_dir(given: Path, option: str) -> Path:
    """Check an output folder option before any work is done (it is created when the first output is written)."""
    check_folder(given, f"{option} {given}")
    return given
