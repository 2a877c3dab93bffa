"""Solver throughput (compile time excluded). Prints one figure per line as ``name: value``.

Machine: the project's 2-core VM (other jobs may share it; take the best of 3 repeats).
- solver_steps_per_s_8_families: one constraint row per family (the paper's eq. 15 form),
- solver_steps_per_s_100_points: the reference design's point sets (~100 rows),
- solver_realtime_factor_1deg: simulated time / wall time at 1° steps, 60 Hz, full point sets,
- solver_us_per_call_1080hz: wall time of one ``advance_to`` call of one 1080 Hz sample (≈ 20 substeps
  of 1° at 60 Hz) with the full point sets — what the ROS dynamics node pays per message (target < 20).
- solver_steps_per_s_bag_replay / solver_realtime_factor_bag_replay: the dynamics stage
  (``orbiter_ros.pipeline.DynamicsStage``, static-equilibrium start included) over the loads of the bundled
  bag ``bags/steady-high-load-a`` (1080 Hz, reference design: persistent tip contact, intermittent
  thrust contact — the in-contact step that matters in a replay); loads computed beforehand, not timed.
All with the default (stabilised) scheme, reference design, a realistic load that keeps contacts active.
Timing: wall clock, best of the repeats (other engineers' jobs share the 2 cores).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from orbiter_ros.model.constraints import build_constraints, one_point_per_family
from orbiter_ros.model.design import load_design
from orbiter_ros.model.solver import OrbiterSolver


def run(s: OrbiterSolver, revs: int) -> tuple[float, int, float]:
    w = 2 * math.pi * 60
    n = 360 * revs
    t = np.arange(1, n + 1) / (360 * 60)
    th = np.mod(w * t, 2 * math.pi)
    L = np.column_stack([300 + 80 * np.sin(th), 3 * np.cos(th), 3 * np.sin(th)])
    s.reset(0.0, 0.0, w)
    s.advance_many(t[:10], th[:10], np.full(10, w), L[:10])  # compile / load cache
    best = math.inf
    steps = 0
    for _ in range(3):
        s.reset(0.0, 0.0, w)
        t0 = time.perf_counter()
        r = s.advance_many(t, th, np.full(n, w), L)
        best = min(best, time.perf_counter() - t0)
        steps = int(r.n_substeps.sum())
    return best, steps, float(t[-1])


def per_call(s: OrbiterSolver, n: int = 1080) -> float:
    w = 2 * math.pi * 60
    t = np.arange(1, n + 1) / 1080
    th = np.mod(w * t, 2 * math.pi)
    L = np.column_stack([300 + 80 * np.sin(th), 3 * np.cos(th), 3 * np.sin(th)])
    best = math.inf
    for _ in range(3):
        s.reset(0.0, 0.0, w)
        t0 = time.perf_counter()
        for i in range(n):
            s.advance_to(t[i], th[i], w, L[i, 0], L[i, 1], L[i, 2])
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def bag_replay(name: str = "steady-high-load-a", repeats: int = 3) -> tuple[float, int, float]:
    """Best wall time (s) of the dynamics stage over a bundled bag's loads, its substeps, simulated time (s)."""
    from orbiter_ros.adapters.bag import RigBagStream
    from orbiter_ros.pipeline import DynamicsStage, IngestStage

    d = load_design()
    chunks = []
    ingest = None
    for rig in RigBagStream(Path(__file__).resolve().parents[1] / "bags" / name):
        if ingest is None:
            ingest = IngestStage(d, rig.pressure_names, "transducers", "/rig/pressures")
        chunks.append(ingest.process(rig))
    stage = DynamicsStage(d)
    stage.warm_up()
    best = math.inf
    steps = 0
    for _ in range(repeats):
        stage.reset()
        t0 = time.perf_counter()
        states = [stage.process(c) for c in chunks]
        best = min(best, time.perf_counter() - t0)
        steps = stage.solver.qp_counts[0] - stage.solver.qp_counts[1]
    sim_t = float(states[-1].t_s[-1] - chunks[0].t_s[0])
    return best, steps, sim_t


def main() -> None:
    d = load_design()
    cs = build_constraints(d)
    print(f"machine: {os.cpu_count()} cores; reference design, {len(cs)} constraint points")
    dt8, n8, _ = run(OrbiterSolver(d, constraints=one_point_per_family(cs)), 100)
    print(f"solver_steps_per_s_8_families: {n8 / dt8:.0f}")
    dt, n, sim_t = run(OrbiterSolver(d), 100)
    print(f"solver_steps_per_s_100_points: {n / dt:.0f}")
    print(f"solver_realtime_factor_1deg: {sim_t / dt:.1f}")
    print(f"solver_us_per_call_1080hz: {per_call(OrbiterSolver(d)):.1f}")
    dtb, nb, sim_b = bag_replay()
    print(f"solver_steps_per_s_bag_replay: {nb / dtb:.0f}")
    print(f"solver_realtime_factor_bag_replay: {sim_b / dtb:.1f}")


if __name__ == "__main__":
    main()
