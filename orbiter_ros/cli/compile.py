"""``orbiter compile``: load the compiled kernels from numba's cache, compiling those missing or out of date."""

from __future__ import annotations

import argparse
import time

from orbiter_ros.cli import command_help
from orbiter_ros.cli._common import add_config_arg, design_of

EPILOG = """\
The first run after an install or a code change compiles the model's numba kernels: about 1.5 min on
2 cores (the solver's advance_kernel most of it). Every later process loads them from numba's cache in
well under a second. `make demo` and `make test` run this once when they set up .venv; the replay and
the nodes say so when they compile instead.

Cache location: the __pycache__ folders beside the sources, or $NUMBA_CACHE_DIR if set (numba's rule;
an installed package in a read-only place uses a per-user cache).

examples:
  orbiter compile
  NUMBA_CACHE_DIR=/tmp/nb orbiter compile     # a separate cache (e.g. for a read-only install)
"""


PRELOAD = ("orbiter_ros.kernels",)
"""Imported by ``orbiter`` with SIGINT held, before the command runs (numba: a Ctrl-C inside it is one line)."""


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "compile", help=command_help("compile"),
        description="Load every compiled kernel the replay and the node suite use, compiling any that numba's "
        "cache does not hold (or holds for older code), and list them with where they came from.",
        formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG)
    add_config_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from orbiter_ros.kernels import compile_notice, kernel_stats, load_all, say_on_stderr

    design = design_of(args)
    t0 = time.perf_counter()
    with compile_notice(say_on_stderr) as notice:
        load_all(design)
    wall = time.perf_counter() - t0
    stats = kernel_stats()
    compiled = dict(notice.compiled)
    width = max(len(s.name) for s in stats)
    print(f"{'kernel':{width}}  {'signatures':>10}  source")
    for s in stats:
        how = "compiled" if s.cache_misses else "cache"
        if s.name in compiled:
            how += f" ({compiled[s.name]:.1f} s)"
        elif s.name in notice.inside:
            how += f" (within {notice.inside[s.name]})"
        print(f"{s.name:{width}}  {s.signatures:>10}  {how}")
    n_miss = sum(1 for s in stats if s.cache_misses)
    paths = sorted({s.cache_path for s in stats})
    print(f"{len(stats)} kernels ready in {wall:.1f} s: {len(stats) - n_miss} from the cache, {n_miss} compiled")
    print("cache: " + ", ".join(paths))
    return 0
