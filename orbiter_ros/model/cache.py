"""Cache of the tables derived from a design, on disk (``.npz``) and per process.

Two tables take most of a cold ``orbiter replay``'s (or a pressure-ingest node's) set-up, and both
depend only on the design and on this package's code:

- the :class:`~orbiter_ros.model.loads.LoadModel`'s per-unit-pressure load tables (~0.12 s);
- the :class:`~orbiter_ros.model.loads.TransducerMap`'s chamber transitions under each transducer
  (~0.4 s of point-in-chamber bisection, ~0.6 s in a fresh process with its imports).

They are kept like numba keeps compiled code: built once, then loaded (~1 ms). An entry is keyed by
what its builder is given, which is not the whole design (``loads.TableInputs``: the wrap, the orbiter
body and the backchamber's pressure regions; ``loads.TransducerInputs``: the wrap and the transducers),
so designs that differ only elsewhere (a seal's stiffness, a clearance: a ``--sweep``) share their
tables; by the other arguments; and by :func:`code_key`, a hash of the modules that compute the tables
and of the numpy, shapely and matplotlib versions, so a code change never reads a stale table. An
unreadable entry is rebuilt and rewritten.

Location: ``$ORBITER_CACHE_DIR``, else ``$XDG_CACHE_HOME/orbiter_ros``, else ``~/.cache/orbiter_ros``;
``ORBITER_CACHE_DIR=off`` (or empty) keeps the tables in memory only. A location that cannot be
written is used read-only or not at all, never an error.

Written by hand: ``joblib.Memory`` does this, but importing it costs ~80 ms of the ~0.4 s it saves.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

CACHE_ENV = "ORBITER_CACHE_DIR"
"""Environment variable: the cache directory; ``off`` or empty disables the disk cache."""
MAX_ENTRIES = 64
"""The oldest entries beyond this many are removed when a new one is written (an entry is ~3 MB at most)."""
_CODE_MODULES = ("cache", "design", "geometry", "involute", "loads")
"""``orbiter_ros.model`` modules whose code determines the cached tables."""

Arrays = dict[str, NDArray[Any]]


def cache_dir() -> Path | None:
    """The disk cache's directory, or None when it is disabled (``ORBITER_CACHE_DIR=off``)."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "orbiter_ros"


@functools.lru_cache(maxsize=1)
def code_key() -> str:
    """Hash of the code behind the cached tables: the modules that compute them and the library versions."""
    from importlib.metadata import PackageNotFoundError, version

    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in _CODE_MODULES:
        h.update((here / f"{name}.py").read_bytes())
    for lib in ("numpy", "shapely", "matplotlib"):  # their versions, without importing them
        try:
            h.update(f"{lib}={version(lib)};".encode())
        except PackageNotFoundError:
            h.update(f"{lib}=?;".encode())
    return h.hexdigest()[:24]


def entry_path(name: str, *key: Any) -> Path | None:
    """The cache file of ``name`` for the key values ``key`` (picklable), or None when the cache is off."""
    d = cache_dir()
    if d is None:
        return None
    h = hashlib.sha256(code_key().encode() + pickle.dumps(key, protocol=4)).hexdigest()[:32]
    return d / f"{name}-{h}.npz"


def cached_arrays(name: str, key: tuple[Any, ...], build: Callable[[], Arrays]) -> Arrays:
    """The arrays ``build()`` returns, from the disk cache when an entry for ``(name, key)`` is there.

    ``build`` may raise (e.g. DesignError): nothing is stored then. Arrays are loaded without pickle.
    """
    path = entry_path(name, *key)
    if path is not None:
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # absent or unreadable: rebuilt below
            pass
    out = build()
    if path is not None:
        _store(path, out)
    return out


def _store(path: Path, arrays: Arrays) -> None:
    """Write an entry atomically (a temporary file renamed into place); errors only skip the write."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem, suffix=".tmp", dir=path.parent)
        try:
            savez: Any = np.savez  # (its stubs take the array names for options)
            with os.fdopen(fd, "wb") as f:
                savez(f, **arrays)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        entries = sorted(path.parent.glob("*.npz"), key=lambda p: p.stat().st_mtime)
        for old in entries[:-MAX_ENTRIES]:
            old.unlink(missing_ok=True)
    except OSError:
        pass
