"""Output paths checked before anything is written: one clear line naming the path, never an OSError traceback.

Used by the command line (its ``--out``, ``--plot``, ``--rrd`` ... options) and by the adapters that create
files for the nodes too (the results bag, the ``.rrd``).
"""

from __future__ import annotations

import os
from pathlib import Path

from orbiter_ros.errors import OrbiterError


def check_folder(folder: Path, what: str, create: bool = False) -> None:
    """Raise OrbiterError (starting with ``what``) if ``folder`` cannot be created or written: a file on its way,
    or its nearest existing folder not writable. ``create``: then create it (and its parents)."""
    existing = next(a for a in (folder, *folder.parents) if a.exists())
    if not existing.is_dir():
        raise OrbiterError(f"{what}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OrbiterError(f"{what}: the folder {existing} is not writable")
    if create:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise OrbiterError(f"{what}: cannot create the folder {folder} ({e.strerror or e})") from None


def check_output_file(path: Path, what: str) -> Path:
    """``path`` if a file can be written there (not a folder; its folder created), else OrbiterError starting
    with ``what``."""
    if path.is_dir():
        raise OrbiterError(f"{what}: is a folder; give a file name")
    check_folder(path.parent, what, create=True)
    return path
