"""The ``orbiter`` command: one entry point, one subcommand per job.

Each subcommand lives in its own module ``orbiter_ros.cli.<name>`` exposing
``register(subparsers) -> None``; the module adds its parser and sets ``func`` to a callable
``(args) -> int``. Errors a user can cause (:class:`orbiter_ros.errors.OrbiterError`) are
printed as one line on stderr with exit code 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence

from orbiter_ros import __version__
from orbiter_ros.errors import OrbiterError

# (module, one-line help), in the order of `orbiter --help`. The command is the module's name with '-' for '_'
# (the '_' spelling is an alias). The help lines live here so that `orbiter --help` imports no subcommand.
SUBCOMMANDS: tuple[tuple[str, str], ...] = (
    ("modes", "natural frequencies (Hz) and mass-normalised mode shapes of a design"),
    ("geometry", "scroll chambers (area, centroid, volume) over a revolution; wrap plot"),
    ("loads", "forcing functions Fz, Mx, My about O_o (and Fr, Ft, Mz) from chamber or transducer pressures"),
    ("simulate", "orbiter forced response with contacts from one revolution of loads"),
    ("rig_sim", "simulate the test rig and write a synthetic rig bag"),
    ("bag_info", "summarise a rig bag and check it against the topic contract"),
    ("recover", "copy the complete part of an MCAP recording cut short into a new bag"),
    ("replay", "replay a rig bag through the model offline (results bag, Rerun recording, report)"),
    ("report", "the replay's report (summary, plots) from a results bag and its rig bag, e.g. of the node suite"),
    ("suite", "run the ROS 2 node suite (ingest, dynamics, monitor, bag replay) on a bag"),
    ("compile", "compile the model's numba kernels now (first run after an install: ~1.5 min)"),
)


def command_help(module: str) -> str:
    """The one-line help of subcommand ``module`` (``orbiter --help``'s list), for its ``add_parser(help=...)``."""
    return dict(SUBCOMMANDS)[module]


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


def command_module(argv: Sequence[str]) -> str:
    """The subcommand module that ``argv`` (without the program name) runs: ``""`` for none (``--help``, ``--version``).

    The top-level options take no value, so the first argument that is not an option names the command.
    """
    word = next((a for a in argv if not a.startswith("-")), "")
    return word.replace("-", "_")


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The top-level parser; with ``argv``, only the subcommand it runs is imported and registered in full.

    The other subcommands are listed by name and one-line help (``orbiter --help`` imports none of them: ~0.1 s
    instead of ~1 s of numpy and numba). With no ``argv`` every subcommand is registered.
    """
    parser = argparse.ArgumentParser(
        prog="orbiter",
        description="Scroll-compressor orbiter axial dynamics: replay rig data through the model "
        "of the orbiting scroll's axial motion (z_o, theta_x, theta_y) with its contact constraints.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"orbiter_ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    want = None if argv is None else command_module(argv)
    for name, summary in SUBCOMMANDS:
        if want is None or want == name:
            importlib.import_module(f"orbiter_ros.cli.{name}").register(sub)
        else:
            dashed = name.replace("_", "-")
            sub.add_parser(dashed, aliases=[name] if dashed != name else [], help=summary, add_help=False)
    return parser


@contextlib.contextmanager
def sigint_held() -> Iterator[list[int]]:
    """SIGINT held while the block runs (in the main thread): the signals that came are in the list yielded.

    A Ctrl-C inside a C extension's import (numpy, numba, llvmlite) can come out as an ImportError, a message from
    a half-built object's ``__del__``, or kill the process; held, it becomes one line and exit 130 afterwards.
    """
    held: list[int] = []
    main_thread = threading.current_thread() is threading.main_thread()
    prev = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum)) if main_thread else None
    try:
        yield held
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, prev)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``orbiter`` command; returns the process exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    with sigint_held() as held:  # the subcommand's module (numpy, numba for some: ~1 s)
        parser = build_parser(argv)
    if held:
        print("orbiter: interrupted", file=sys.stderr)
        return 130
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    # what the command imports first (its module's PRELOAD: numba, rerun, matplotlib; ~1 s), held the same way
    # (after parse_args: `orbiter CMD --help` imports none of it)
    with sigint_held() as held:
        for name in getattr(sys.modules.get(args.func.__module__), "PRELOAD", ()):
            importlib.import_module(name)
    if held:
        print(f"orbiter {args.command}: interrupted", file=sys.stderr)
        return 130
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
