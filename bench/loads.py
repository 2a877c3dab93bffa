"""Benchmark: gas-load evaluation throughput (samples/s), per-chamber and transducer input, and per-call overhead.

Prints ``figure_name: value`` lines. Run: ``python bench/loads.py``.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable

import numpy as np

from orbiter_ros.model.design import load_design
from orbiter_ros.model.loads import AgeHistory, LoadModel, synthetic_chamber_pressures


def _best(fn: Callable[[], object], repeat: int = 5) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    print(f"machine: {platform.machine()} {platform.processor() or ''}".strip() + f", {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    d = load_design()
    t0 = time.perf_counter()
    lm = LoadModel(d)
    print(f"load_model_init_s: {time.perf_counter() - t0:.3f}")
    n = 1_000_000
    rng = np.random.default_rng(0)
    th = np.sort(rng.uniform(0, 200 * np.pi, n))
    # the input pressures (not timed): a polytropic cycle on a 0.1° grid, taken at the nearest grid angle
    grid = np.arange(3600) * (2 * np.pi / 3600)
    on_grid = synthetic_chamber_pressures(d, grid, 1.0e6, 3.0e6)
    k = np.rint(np.mod(th, 2 * np.pi) / (2 * np.pi / 3600)).astype(np.int64) % 3600
    pres = {name: v[k] for name, v in on_grid.items()}
    pb = np.full(n, 1.8e6)
    lm.from_chamber_pressures(th[:10], {k: v[:10] for k, v in pres.items()}, pb[:10])  # compile / warm up
    dt = _best(lambda: lm.from_chamber_pressures(th, pres, pb), 3)
    print(f"loads_samples_per_s: {n / dt:.0f}")
    tm = lm.transducers
    readings = {}
    full = lm.pressure_matrix(th, pres, pb)[1]
    for i, name in enumerate(tm.names):
        ix = tm.chamber_index(i, th)
        readings[name] = np.where(ix >= 0, full[np.arange(n), np.maximum(ix, 0)], 1.5e6)
    dt = _best(lambda: lm.from_transducers(th, readings, pb), 3)
    print(f"loads_samples_per_s_transducers: {n / dt:.0f}")
    one = {k: v[:1] for k, v in pres.items()}
    reps = 2000
    t = time.perf_counter()
    for i in range(reps):
        lm.from_chamber_pressures(th[i:i + 1], one, pb[:1])
    print(f"loads_per_call_us: {(time.perf_counter() - t) / reps * 1e6:.1f}")
    hist = AgeHistory(tm.n_bins)
    one_t = {k: v[:1] for k, v in readings.items()}
    t = time.perf_counter()
    for i in range(reps):
        lm.from_transducers(th[i:i + 1], one_t, pb[:1], history=hist)
    print(f"loads_per_call_us_transducers: {(time.perf_counter() - t) / reps * 1e6:.1f}")


if __name__ == "__main__":
    main()
