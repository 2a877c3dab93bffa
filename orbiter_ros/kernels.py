"""The package's compiled (numba) kernels: load or compile them ahead, and say so while numba compiles.

numba compiles a kernel at its first call and keeps the machine code on disk (``cache=True``: in the
``__pycache__`` folders beside the sources, or under ``$NUMBA_CACHE_DIR``). A later process loads it in well
under a second. The first run after an install or a change of the code compiles instead: about 1.5 min on this
project's 2-core machine, almost all of it the solver's ``advance_kernel`` with the QP it inlines (the inlining is
what makes the step fast: without it the solver is ~25 % slower and compiles in ~35 s). Without a word that
looks like a hang, so:

- :func:`compile_notice` reports each compile as it starts (a numba event listener: it fires on a cache miss
  only, never for a kernel loaded from the cache);
- :func:`load_all` loads (or compiles) every kernel the replay and the nodes use, as ``orbiter compile`` and
  the Makefile's set-up do, and :func:`kernel_stats` says which came from the cache.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from numba.core import event as numba_event
from numba.core.registry import CPUDispatcher

from orbiter_ros.model.design import Design

FIRST_COMPILE_S = 90.0
"""About how long a first compile of every kernel takes on this project's 2-core machine (s; measured 70–93)."""
NOTICE = (f"numba is compiling the model's kernels, once after an install or a code change (all of them: about "
          f"{FIRST_COMPILE_S / 60:.1f} min on 2 cores); later runs load them from its cache in under a second. "
          f"`orbiter compile` does this ahead")


def _package_kernel(dispatcher: Any) -> str | None:
    """``module.function`` of a kernel of this package, else None."""
    fn = getattr(dispatcher, "py_func", None)
    mod = getattr(fn, "__module__", "") or ""
    if not mod.startswith("orbiter_ros."):
        return None
    return f"{mod.removeprefix('orbiter_ros.')}.{fn.__qualname__}"  # type: ignore[union-attr]


class CompileNotice(numba_event.Listener):  # type: ignore[misc]
    """Reports numba compiles of this package's kernels through ``say`` (one line each).

    The first compile is preceded by :data:`NOTICE`; kernels compiled inside another's compile (callees that
    are not inlined) count as part of it. ``compiled`` lists ``(kernel, seconds)`` of the outermost ones,
    ``inside`` maps each of those callees to the kernel whose compile included it.
    """

    def __init__(self, say: Callable[[str], None]) -> None:
        self.say = say
        self.compiled: list[tuple[str, float]] = []
        self.inside: dict[str, str] = {}
        self._depth = 0
        self._t0 = 0.0
        self._name = ""

    def on_start(self, event: Any) -> None:
        name = _package_kernel(event.data.get("dispatcher"))
        if name is None:
            return
        self._depth += 1
        if self._depth == 1:
            if not self.compiled and not self._name:
                self.say(NOTICE)
            self._name, self._t0 = name, time.perf_counter()
            self.say(f"  compiling {name} ...")
        else:
            self.inside[name] = self._name

    def on_end(self, event: Any) -> None:
        if _package_kernel(event.data.get("dispatcher")) is None:
            return
        self._depth -= 1
        if self._depth == 0:
            self.compiled.append((self._name, time.perf_counter() - self._t0))

    @property
    def seconds(self) -> float:
        return sum(s for _, s in self.compiled)


@contextlib.contextmanager
def compile_notice(say: Callable[[str], None]) -> Iterator[CompileNotice]:
    """Within the block, say when numba compiles one of this package's kernels; at its end, how long it took."""
    listener = CompileNotice(say)
    with numba_event.install_listener("numba:compile", listener):
        yield listener
    if listener.compiled:
        say(f"compiled {len(listener.compiled)} kernel(s) in {listener.seconds:.1f} s; cached for later runs")


def say_on_stderr(text: str) -> None:
    """Print a line on stderr (above a tqdm progress bar if one is shown)."""
    try:
        from tqdm import tqdm

        tqdm.write(text, file=sys.stderr)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        print(text, file=sys.stderr)


def load_all(design: Design) -> None:
    """Load (or compile) every kernel the offline replay and the nodes run: each pipeline stage's warm-up on
    transducer input, the bag scan's and the results bag's compiled parts."""
    from orbiter_ros.adapters import _mcap_scan
    from orbiter_ros.adapters.results import warm_up_cdr
    from orbiter_ros.contract import probe_channels
    from orbiter_ros.model.wobble import OrderAnalyzer
    from orbiter_ros.pipeline import Pipeline

    names = [t.name for t in design.instrumentation.transducers] + ["backchamber"]
    Pipeline(design, names, probe_channels(design)).warm_up()
    _mcap_scan.warm_up()
    warm_up_cdr()
    OrderAnalyzer.warm_up()


@dataclass(frozen=True)
class KernelStat:
    """One kernel of this package in this process: its compiled signatures, how many came from the cache."""

    name: str
    signatures: int
    cache_hits: int
    cache_misses: int
    cache_path: str


def kernel_stats() -> list[KernelStat]:
    """Every kernel of this package's loaded modules that has run in this process (sorted by name)."""
    seen: dict[str, KernelStat] = {}
    for modname, mod in list(sys.modules.items()):
        if not modname.startswith("orbiter_ros.") or mod is None:
            continue
        for obj in list(vars(mod).values()):
            name = _package_kernel(obj) if isinstance(obj, CPUDispatcher) else None
            if name is None or name in seen or not obj.signatures:
                continue
            st = obj.stats
            seen[name] = KernelStat(name, len(obj.signatures), sum(st.cache_hits.values()),
                                    sum(st.cache_misses.values()), str(st.cache_path))
    return [seen[k] for k in sorted(seen)]
