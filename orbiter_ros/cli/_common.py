"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse


def add_config_arg(p: argparse.ArgumentParser) -> None:
    """``--config FILE``: a design YAML; default the bundled reference design."""
    p.add_argument("--config", metavar="FILE", default=None,
                   help="design file (YAML, SI units); default: the bundled reference design "
                   "config/reference_compressor.yaml")
