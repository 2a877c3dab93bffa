"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable
from pathlib import Path

from orbiter_ros.errors import OrbiterError

DEFAULT_BAG = "steady-high-load-a"
"""The bundled bag replayed when none is given."""


def add_config_arg(p: argparse.ArgumentParser) -> None:
    """``--config FILE``: a design YAML; default the bundled reference design."""
    p.add_argument("--config", metavar="FILE", default=None,
                   help="design file (YAML, SI units); default: the bundled reference design "
                   "config/reference_compressor.yaml")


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
