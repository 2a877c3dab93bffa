"""Solver throughput (compile time excluded). Prints one figure per line as ``name: value``.

Machine: the project's 2-core VM (other jobs may share it; take the best of 3 repeats).
The input is what the product feeds the solver: samples at the rig's 1080 Hz (contract.SAMPLE_RATE_HZ), each
advanced with ``step_deg`` = 1° substeps at 60 Hz (20 substeps per sample), through ``advance_many``.
- solver_steps_per_s_8_families: one constraint row per family (the paper's eq. 15 form),
- solver_steps_per_s_100_points: the reference design's point sets (~100 rows),
- solver_realtime_factor_1deg: simulated time / wall time at 1° steps, 60 Hz, eight families
  (SPEC §6: >= 46x <=> 1,000,000 steps/s); ``..._100_points``: the same with the full point sets,
- ``..._one_step_per_sample``: the same runs with one sample per 1° step (21600 Hz samples): each step then
  also pays the per-sample outputs (~72 floats packed, copied out to the result arrays),
- solver_us_per_call_1080hz: wall time of one ``advance_to`` call of one 1080 Hz sample (≈ 20 substeps
  of 1° at 60 Hz) with the full point sets — what the ROS dynamics node pays per message (target < 20).
- solver_steps_per_s_bag_replay / solver_realtime_factor_bag_replay: the dynamics stage
  (``orbiter_ros.pipeline.DynamicsStage``, static-equilibrium start included) over the loads of the bundled
  bag ``bags/steady-high-load-a`` (1080 Hz, reference design: persistent tip contact, intermittent
  thrust contact — the in-contact step that matters in a replay); loads computed beforehand, not timed.
All with the default (stabilised) scheme, impact location on, reference design, a realistic load that keeps
contacts active. Timing: wall clock, best of the repeats (other engineers' jobs share the 2 cores).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np

from orbiter_ros.contract import SAMPLE_RATE_HZ
from orbiter_ros.model.constraints import build_constraints, one_point_per_family
from orbiter_ros.model.design import Design, load_design
from orbiter_ros.model.solver import OrbiterSolver


def run(s: OrbiterSolver, revs: int, rate_hz: float = SAMPLE_RATE_HZ) -> tuple[float, int, float]:
    """Best wall time (s) of ``revs`` revolutions at 60 Hz with samples at ``rate_hz``, substeps, simulated time."""
    w = 2 * math.pi * 60
    n = round(rate_hz / 60 * revs)
    t = np.arange(1, n + 1) / rate_hz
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


def bag_replay(name: str = "steady-high-load-a", repeats: int = 3,
               design: Design | None = None) -> tuple[float, int, float]:
    """Best wall time (s) of the dynamics stage over a bundled bag's loads (the ingest stage's, not timed), its
    substeps, simulated time (s); ``design`` defaults to the reference design."""
    from orbiter_ros.adapters.bag import RigBagStream
    from orbiter_ros.pipeline import DynamicsStage, IngestStage

    d = design if design is not None else load_design()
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
        steps = stage.solver.step_counts[0]
    sim_t = float(states[-1].t_s[-1] - chunks[0].t_s[0])
    return best, steps, sim_t


def main() -> None:
    d = load_design()
    cs = build_constraints(d)
    print(f"machine: {os.cpu_count()} cores; reference design, {len(cs)} constraint points; samples at "
          f"{SAMPLE_RATE_HZ:g} Hz, 1 deg substeps at 60 Hz")
    c8 = one_point_per_family(cs)
    dt8, n8, sim8 = run(OrbiterSolver(d, constraints=c8), 200)
    print(f"solver_steps_per_s_8_families: {n8 / dt8:.0f}")
    dt, n, sim_t = run(OrbiterSolver(d), 200)
    print(f"solver_steps_per_s_100_points: {n / dt:.0f}")
    print(f"solver_realtime_factor_1deg: {sim8 / dt8:.1f}")
    print(f"solver_realtime_factor_1deg_100_points: {sim_t / dt:.1f}")
    dt1, n1, _ = run(OrbiterSolver(d, constraints=c8), 100, rate_hz=360 * 60)
    print(f"solver_steps_per_s_8_families_one_step_per_sample: {n1 / dt1:.0f}")
    dt1, n1, _ = run(OrbiterSolver(d), 100, rate_hz=360 * 60)
    print(f"solver_steps_per_s_100_points_one_step_per_sample: {n1 / dt1:.0f}")
    print(f"solver_us_per_call_1080hz: {per_call(OrbiterSolver(d)):.1f}")
    dtb, nb, sim_b = bag_replay()
    print(f"solver_steps_per_s_bag_replay: {nb / dtb:.0f}")
    print(f"solver_realtime_factor_bag_replay: {sim_b / dtb:.1f}")


if __name__ == "__main__":
    main()
