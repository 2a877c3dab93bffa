"""ROS replay benchmark: each bundled bag through the whole node suite over DDS, as fast as lossless allows.

Starts pressure_ingest, dynamics and monitor as separate processes, plays the bag with bag_replay
(rate 0 = flow-controlled lock-step, window 200 samples), records the outputs, and prints per bag and
overall (headline figures as ``name: value``):

- ``ros_replay_realtime_factor``: bag duration / wall time of the replay, the slowest bag;
- ``ros_replay_messages_lost``: samples published without their output coming back, all bags;
- ``ros_latency_median_ms`` / ``ros_latency_p99_ms``: crank sample published by bag_replay → its
  ``/orbiter/state`` published by the dynamics node (through ingest, the ingest block of up to
  ``block_samples`` = 20 samples or 5 ms, and dynamics; CLOCK_MONOTONIC in both processes), over all
  samples of all bags; with flow control the queue of up to ``window`` samples in flight is part of it —
  ``--window 1`` measures the bare pipeline latency (with up to ``block_period_ms`` = 5 ms per internal hop);
- ``ros_replay_messages_per_s``: rig messages published per second (3 topics per sample);
- ``ros_replay_realtime_factor_composed``: the same with the three processing nodes in one process;
- ``ros_cpu_us_per_sample_<node>`` and ``ros_cpu_us_per_sample_total``: CPU time (user + sys, every thread
  of the process, from ``/proc``) per sample between a node's first sample and its stop, the median over the
  bags; the CPU figures do not depend on what else runs on the machine as much as the wall-clock ones
  (other processes share the 2 cores).

- ``suite_cli_s`` / ``suite_first_sample_s``: a cold ``orbiter suite --no-report`` process on the default 2 s
  bag (its look at the ROS domain, the nodes' start-ups, the replay, the stop), the fastest of ``--cli-runs``
  (default 3): the whole command, and from its start to bag_replay's first sample ("the suite is up" in its log).
- ``suite_interrupt_s``: SIGINT to a cold ``orbiter suite`` during its look at the ROS domain (its four nodes
  started and held at their start gates, the probe looking) until it has exited 130 with none of its processes
  left, the slowest of ``--cli-runs``.

Per bag it also prints each node's messages taken and published per sample.

Usage: ``python bench/ros_replay.py [--window N] [--bags a,b] [--cli-runs N]``. Machine: 2 cores (shared).
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def suite_cli(tmp: Path, runs: int, domain_id: int = 190) -> tuple[float, float]:
    """The fastest of ``runs`` cold ``orbiter suite --no-report --quiet`` processes on the default bag: the whole
    command (s) and its start to bag_replay's first sample (s, from the log line's ROS time stamp)."""
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    total, first = [], []
    for i in range(runs):
        out = tmp / f"cli-{i}"
        t0 = time.time()
        r = subprocess.run([sys.executable, "-m", "orbiter_ros", "suite", "--out", str(out), "--no-report", "--quiet"],
                           capture_output=True, text=True, env=env, timeout=600, check=False)
        total.append(time.time() - t0)
        if r.returncode != 0:
            raise SystemExit(f"orbiter suite failed (exit {r.returncode}): {r.stderr[-2000:]}")
        up = re.search(r"\[(\d+\.\d+)\] \[bag_replay\]: the suite is up", (out / "logs" / "bag_replay.log").read_text())
        if up is None:
            raise SystemExit(f"no 'the suite is up' line in {out / 'logs' / 'bag_replay.log'}")
        first.append(float(up.group(1)) - t0)
        print(f"  orbiter suite (cold process, default bag): {total[-1]:.2f} s in all, first sample after "
              f"{first[-1]:.2f} s")
    return min(total), min(first)


def suite_interrupt(tmp: Path, runs: int, domain_id: int = 191) -> float:
    """The slowest of ``runs``: SIGINT to a cold ``orbiter suite`` once its four nodes are held at their gates and
    its probe looks at the domain, to the exit (130) of the suite with none of its processes left (s)."""
    from orbiter_ros.suite import processes_on_domain

    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}

    def nodes() -> list[int]:
        return processes_on_domain(domain_id, b"orbiter_ros.nodes.")

    def probe() -> list[int]:
        return processes_on_domain(domain_id, b"orbiter_suite_probe")

    took = []
    for i in range(runs):
        p = subprocess.Popen([sys.executable, "-m", "orbiter_ros", "suite", "--out", str(tmp / f"int-{i}"),
                              "--no-report"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env,
                             start_new_session=True)
        t_end = time.monotonic() + 120
        while not (len(nodes()) == 4 and probe()) and p.poll() is None and time.monotonic() < t_end:
            time.sleep(0.02)
        if p.poll() is not None or time.monotonic() >= t_end:
            p.kill()
            raise SystemExit("orbiter suite ended, or its nodes were not seen, before its look at the domain ended")
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
        while nodes() or probe():
            if time.monotonic() > t0 + 60:
                raise SystemExit("processes of the interrupted orbiter suite left running")
            time.sleep(0.01)
        took.append(time.monotonic() - t0)
        if p.returncode != 130:
            raise SystemExit(f"orbiter suite interrupted: exit {p.returncode}, not 130: {err[-2000:]!r}")
        print(f"  orbiter suite interrupted during its look at the domain: exit 130, all stopped after "
              f"{took[-1]:.2f} s")
    return max(took)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--window", type=int, default=200, help="samples in flight (flow control)")
    ap.add_argument("--bags", default="")
    ap.add_argument("--no-composed", action="store_true", help="skip the one-process (composed) run")
    ap.add_argument("--cli-runs", type=int, default=3, help="cold orbiter suite processes timed (0: none)")
    args = ap.parse_args()
    from orbiter_ros.cli._common import bundled_bags_dir
    from orbiter_ros.suite import run_replay

    bags = sorted(p for p in bundled_bags_dir().iterdir() if (p / "metadata.yaml").is_file())
    if args.bags:
        bags = [b for b in bags if b.name in args.bags.split(",")]
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; window {args.window} samples")
    rows = []
    cpu: dict[str, list[float]] = {}
    lat_med, lat_p99 = [], []
    composed: list[float] = []
    cli: tuple[float, float] | None = None
    interrupt: float | None = None
    with tempfile.TemporaryDirectory() as tmp:
        if args.cli_runs > 0:
            cli = suite_cli(Path(tmp), args.cli_runs)
            interrupt = suite_interrupt(Path(tmp), args.cli_runs)
        if not args.no_composed:
            for i, bag in enumerate(bags):
                c = run_replay(bag, Path(tmp) / f"c-{bag.name}", rate=0.0, window=args.window, domain_id=170 + i,
                               composed=True)
                composed.append(c["realtime_factor"])
                print(f"  composed {bag.name:22s} {c['realtime_factor']:6.2f}x real time  lost {c['messages_lost']}")
        for i, bag in enumerate(bags):
            s = run_replay(bag, Path(tmp) / bag.name, rate=0.0, window=args.window, domain_id=150 + i)
            rows.append(s)
            lat_med.append(s["latency_median_ms"])
            lat_p99.append(s["latency_p99_ms"])
            print(f"  {bag.name:22s} {s['samples_published']:6d} samples {s['bag_duration_s']:6.2f} s  "
                  f"{s['realtime_factor']:6.2f}x real time  lost {s['messages_lost']}  late {s['late_samples']}  "
                  f"latency median {s['latency_median_ms']:.2f} ms p99 {s['latency_p99_ms']:.2f} ms  "
                  f"{s['messages_per_s_published']:.0f} msgs/s")
            for name, rep in [("bag_replay", s.get("cpu", {})), *s.get("node_cpu", {}).items()]:
                if rep.get("samples"):
                    cpu.setdefault(name, []).append(rep["cpu_us_per_sample"])
                    print(f"    {name:16s} {rep['cpu_us_per_sample']:7.1f} us CPU/sample  takes "
                          f"{rep['takes_per_sample']:.2f}  publishes {rep['publishes_per_sample']:.2f} per sample  "
                          f"threads {rep['threads_us_per_sample']}")
    rtf = min(r["realtime_factor"] for r in rows)
    print(f"ros_replay_realtime_factor: {rtf:.2f}")
    if composed:
        print(f"ros_replay_realtime_factor_composed: {min(composed):.2f}")
    print(f"ros_replay_messages_lost: {sum(r['messages_lost'] for r in rows)}")
    print(f"ros_latency_median_ms: {float(np.median(lat_med)):.2f}")
    print(f"ros_latency_p99_ms: {float(np.max(lat_p99)):.2f}")
    print(f"ros_replay_messages_per_s: {min(r['messages_per_s_published'] for r in rows):.0f}")
    for name, v in cpu.items():
        print(f"ros_cpu_us_per_sample_{name}: {float(np.median(v)):.0f}")
    if cpu:
        print(f"ros_cpu_us_per_sample_total: {sum(float(np.median(v)) for v in cpu.values()):.0f}")
    if cli is not None:
        print(f"suite_cli_s: {cli[0]:.2f}")
        print(f"suite_first_sample_s: {cli[1]:.2f}")
    if interrupt is not None:
        print(f"suite_interrupt_s: {interrupt:.2f}")
    met = rtf >= 2 and all(r["messages_lost"] == 0 for r in rows)
    print(f"target: >= 2x real time, 0 lost  ->  {'met' if met else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
