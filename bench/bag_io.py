"""Benchmark: rig-bag streaming read (the replay's input path) and the rig simulator.

Machine: 2 cores (the project's reference machine). Prints one ``figure_name: value`` per line.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from orbiter_ros.adapters.bag import RigBagStream, iter_samples
from orbiter_ros.cli.rig_sim import write_rig_bag
from orbiter_ros.model.rig import get_scenario, simulate_rig

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    print("machine: 2 cores")
    bag = ROOT / "bags" / "steady-high-load-a"
    best = 0.0
    for _ in range(3):
        t0 = time.perf_counter()
        n = sum(len(c) for c in iter_samples(bag))
        best = max(best, n / (time.perf_counter() - t0))
    print(f"bag_read_samples_per_s: {best:.0f}")
    print(f"bag_read_x_realtime_at_2160hz: {best / 2160:.1f}")
    t0 = time.perf_counter()
    n = sum(len(c) for c in RigBagStream(bag))
    print(f"rigchunk_stream_samples_per_s: {n / (time.perf_counter() - t0):.0f}")
    s = get_scenario("steady-high-load-a")
    t0 = time.perf_counter()
    run = simulate_rig(s, duration_s=2.0)
    t1 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        write_rig_bag(run, Path(d) / "bag")
    t2 = time.perf_counter()
    print(f"rig_sim_2s_bag_simulate_s: {t1 - t0:.1f}")
    print(f"rig_sim_2s_bag_write_s: {t2 - t1:.2f}")


if __name__ == "__main__":
    main()
