"""The ``orbiter`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module ``orbiter_ros.cli.<name>`` exposing
``register(subparsers) -> None``; the module adds its parser and sets ``func`` to a callable
``(args) -> int``. Errors a user can cause (:class:`orbiter_ros.errors.OrbiterError`) are
printed as one line on stderr with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence

from orbiter_ros import __version__
from orbiter_ros.errors import OrbiterError

# Order here is the order in `orbiter --help`.
SUBCOMMANDS = (
    "modes",
    "geometry",
    "loads",
    "simulate",
    "rig_sim",
    "bag_info",
    "recover",
    "replay",
    "suite",
    "compile",
)

EPILOG = """\
typical session:
  orbiter modes                       natural frequencies of the bundled reference design
  orbiter replay                      replay a bundled rig bag through the model -> out/replay/
  orbiter replay BAG --spawn          ... your own bag, watched live in a Rerun viewer
  orbiter compile                     the model's numba kernels, ahead (first run after an install: ~1.5 min)
  orbiter recover BAG OUT             a recording cut short (killed, power lost) -> a bag replay reads

Units are SI throughout (m, rad, N, N m, Pa, s), except in the Rerun recording, which shows µm, mrad
and bar (named in its entity paths, e.g. model/wobble/z_o_um). Frames and sign conventions: docs/model.md.
"""


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every available subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="orbiter",
        description="Scroll-compressor orbiter axial dynamics: replay rig data through the model "
        "of the orbiting scroll's axial motion (z_o, theta_x, theta_y) with its contact constraints.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"orbiter_ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        try:
            mod = importlib.import_module(f"orbiter_ros.cli.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"orbiter_ros.cli.{name}":
                continue  # not built yet
            raise
        mod.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``orbiter`` command; returns the process exit code."""
    # build_parser imports numpy and numba (~1 s). A Ctrl-C inside a C extension's import can come out as an
    # ImportError or kill the process, so it is held until the imports are done: then "interrupted", exit 130
    held: list[int] = []
    main_thread = threading.current_thread() is threading.main_thread()
    prev = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum)) if main_thread else None
    try:
        parser = build_parser()
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, prev)
    if held:
        print("orbiter: interrupted", file=sys.stderr)
        return 130
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except OrbiterError as e:
        print(f"orbiter {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (e.g. `orbiter ... | head`): quiet, as a shell tool is
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at the interpreter's exit
        return 141
    except OSError as e:  # the file system refused (a full disk, permissions): say which file, not a traceback
        where = ": ".join(str(f) for f in (e.filename, e.filename2) if f is not None)
        print(f"orbiter {args.command}: error: {where + ': ' if where else ''}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"orbiter {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
