"""Offline replay speed: ``orbiter replay`` (in-process ``replay()``) on each bundled bag, whole pipeline.

What is timed (wall clock, ``time.perf_counter``; ``summary["timings"]`` of orbiter_ros.replay):

- one-time, per process: the imports (orbiter_ros, rosbags, rerun, matplotlib, numba) and the
  first run's numba cache load (a 200-sample warm-up replay);
- per replay, set-up: opening the bag, building the pipeline (LoadModel tables, TransducerMap,
  static equilibrium), opening the results bag and the ``.rrd``;
- per replay, the **streaming loop** (wall clock): reading the bag + pipeline (ingest, dynamics,
  monitor) + results bag + Rerun recording + report accumulation, including closing the results
  bag and flushing the ``.rrd``. The dynamics stage runs on its own thread (a compiled solver call that
  releases the GIL) overlapped with the rest, so the loop's parts on the replay thread are printed
  (read, wait = waiting for the dynamics thread, pipeline_main = checks + ingest + monitor, results
  bag, rerun, report) and the dynamics thread's own time beside them. This is what scales with the
  bag length, and the headline ``replay_realtime_factor`` is its real-time factor (data duration /
  loop time) on the slowest bag;
  the same replays with the dynamics on the replay thread (``threaded=False``) are printed as the
  sequential reference;
- per replay, the plots (the four PNGs), and the end-to-end figure (set-up + loop + plots);
- a cold ``orbiter replay`` process on the default bag (interpreter start to exit), first with an empty
  cache of design tables (``replay_cli_first_run_s``), then with it filled (``replay_cli_s``);
- once, the **steady state**: one replay of 30 s of rig data (``steady-high-load-a``'s 2 s tiled, as
  ``bench/longrun.py``), whole pipeline (``replay_steady_realtime_factor``), and how much longer the slowest
  bag's loop takes than its samples at that rate (``replay_fixed_cost_ms``: the per-replay costs that a 2-3 s
  bag cannot spread: the pipeline's start and drain, closing the results bag and the ``.rrd``, Rerun's
  per-entity cost of a logged batch).

``replay_dynamics_bound_realtime_factor``: the slowest bag's data duration over its dynamics thread's CPU time,
the ceiling of the loop on this machine if everything else were free and perfectly overlapped (the solver's
calls are serial in time).

The results-bag write path is measured on its own (the pipeline outputs of the first bag written
with rosbags' per-message ``Writer.write`` and with the block writer), before/after.

Machine: the figures are for the 2-core machine this runs on (shared; the load average is printed).
Prints ``figure_name: value`` lines. Run: ``python bench/replay.py [--reps N]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BAGS = ("steady-high-load-a", "steady-high-load-b", "startup")
STEADY_S = 30.0
"""Seconds of rig data in the steady-state replay (``replay_steady_realtime_factor``)."""
PARTS = ("read_s", "wait_s", "pipeline_main_s", "results_bag_s", "rerun_s", "report_s")
"""The streaming loop's parts on the replay thread (``wait_s``: waiting for the dynamics thread)."""


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def results_bag_cost(chunks: list[Any], tmp: Path) -> dict[str, dict[str, float]]:
    """µs per sample to write the pipeline outputs, by part: rosbags per-message path vs the block writer.

    Parts: ``messages`` (the four per-sample topics), ``events`` (the DiagnosticArray of contact
    episodes), ``open_close`` (creating the bag; closing it: last chunk's zstd, summary, metadata.yaml).
    """
    from orbiter_ros.adapters.results import ResultsBag

    n = sum(len(c.state) for c in chunks)
    out: dict[str, dict[str, float]] = {}
    clock = time.perf_counter
    for batched in (False, True, False, True):
        p = tmp / f"rb-{batched}" / "results"
        shutil.rmtree(p.parent, ignore_errors=True)
        t = dict.fromkeys(("messages", "events", "open_close"), 0.0)
        t0 = clock()
        rb = ResultsBag(p, True, batched=batched)
        t["open_close"] += clock() - t0
        for c in chunks:
            ev, c.monitor.events = c.monitor.events, []
            t0 = clock()
            rb.write(c.loads, c.state, c.monitor)
            t1 = clock()
            if ev:
                rb.write_events(int(c.state.stamp_ns[-1]), ev)
            t["events"] += clock() - t1
            t["messages"] += t1 - t0
            c.monitor.events = ev
        t0 = clock()
        rb.close()
        t["open_close"] += clock() - t0
        key = "block" if batched else "per_message"
        us = {k: v / n * 1e6 for k, v in t.items()}
        us["total"] = sum(us.values())
        if key not in out or us["total"] < out[key]["total"]:
            out[key] = us
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--reps", type=int, default=5,
                    help="replays per bag (the fastest loop is reported; the shared VM varies +-30 %% between runs)")
    ap.add_argument("--no-cli", action="store_true", help="skip the cold CLI process run")
    args = ap.parse_args()

    print(f"machine: {os.cpu_count()} cores, {cpu_model()}, Python {platform.python_version()}, "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())} (shared machine)")
    t0 = time.perf_counter()
    import matplotlib  # noqa: F401  (the plots' import, timed with the rest)
    import rerun  # noqa: F401

    from orbiter_ros.model.design import load_design
    from orbiter_ros.replay import ReplayOptions, replay

    design = load_design()
    t_import = time.perf_counter() - t0
    tmp = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    try:
        t0 = time.perf_counter()
        replay(ROOT / "bags" / BAGS[0], design, ReplayOptions(out_dir=tmp / "warm", progress=False, max_samples=200))
        t_warm = time.perf_counter() - t0
        print(f"one-time: imports {t_import:.2f} s; first (warm-up, 200-sample) replay {t_warm:.2f} s "
              "(numba cache load + set-up + plots)")
        print("per bag (fastest of the reps; per-sample costs in us/sample of the streaming loop):")
        rows: list[tuple[str, dict[str, Any]]] = []
        seq: list[tuple[str, dict[str, Any]]] = []
        captured: list[Any] = []
        for name in BAGS:
            for threaded in (True, False):
                best: dict[str, Any] | None = None
                for rep in range(args.reps):
                    grab = captured.append if (name == BAGS[0] and rep == 0 and threaded) else None
                    s = replay(ROOT / "bags" / name, design,
                               ReplayOptions(out_dir=tmp / f"{name}-{threaded}-{rep}", progress=False, on_chunk=grab,
                                             threaded=threaded))
                    if best is None or s["timings"]["stream_s"] < best["timings"]["stream_s"]:
                        best = s
                assert best is not None
                tm, n = best["timings"], best["samples"]
                per = {p: tm[p] / n * 1e6 for p in PARTS}
                (rows if threaded else seq).append((name, best))
                print(f"  {name} ({'dynamics thread' if threaded else 'sequential'}): {n} samples, "
                      f"{best['duration_s']:.3f} s of data; streaming loop {tm['stream_s']:.3f} s "
                      f"= {best['stream_realtime_factor']:.2f}x real time ({tm['stream_s'] / n * 1e6:.1f} us/sample; "
                      "replay thread: " + ", ".join(f"{p[:-2]} {v:.1f}" for p, v in per.items())
                      + f"; dynamics thread {tm['pipeline_s'] / n * 1e6:.1f}); CPU us/sample: replay thread "
                      f"{tm['stream_cpu_s'] / n * 1e6:.1f}, dynamics thread {tm['pipeline_cpu_s'] / n * 1e6:.1f}; "
                      f"set-up {tm['setup_s']:.2f} s, plots "
                      f"{tm['plots_s']:.2f} s; end to end {tm['total_s']:.2f} s = "
                      f"{best['realtime_factor']:.2f}x real time")
        cost = results_bag_cost(captured, tmp)
        slow = min(rows, key=lambda r: r[1]["stream_realtime_factor"])
        # the ceiling set by reading + pipeline alone: the slowest bag's loop with every output off
        bare = max(replay(ROOT / "bags" / slow[0], design,
                           ReplayOptions(out_dir=tmp / f"bare-{rep}", progress=False, rrd=False, results_bag=False,
                                         report=False))["stream_realtime_factor"] for rep in range(args.reps))
        slow_e2e = min(rows, key=lambda r: r[1]["realtime_factor"])
        # steady state: one long replay (the steady bag's 2 s tiled to STEADY_S, as bench/longrun.py), so the
        # per-replay fixed costs are spread over STEADY_S / 2 times more samples
        from longrun import rig_stream

        from orbiter_ros.contract import SAMPLE_RATE_HZ

        n_long = round(STEADY_S * SAMPLE_RATE_HZ)
        steady = min((replay(Path("steady-tiled"), design, ReplayOptions(
            out_dir=tmp / f"steady-{rep}", progress=False, rig_chunks=rig_stream(n_long, 512), total_samples=n_long))
            for rep in range(3)), key=lambda s: s["timings"]["stream_s"])
        us_long = steady["timings"]["stream_s"] / steady["samples"] * 1e6
        fixed_ms = (slow[1]["timings"]["stream_s"] - slow[1]["samples"] * us_long * 1e-6) * 1e3
        if not args.no_cli:
            # a cold process, first with an empty table cache (a new machine), then twice with it filled
            env = {**os.environ, "ORBITER_CACHE_DIR": str(tmp / "table-cache")}
            t_cli: list[float] = []
            for k in range(3):
                t0 = time.perf_counter()
                r = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", "--out", str(tmp / f"cli{k}"),
                                    "--quiet"], capture_output=True, text=True, check=False, env=env)
                t_cli.append(time.perf_counter() - t0)
                if r.returncode != 0:
                    print(r.stderr, file=sys.stderr)
                    return 1
            dur = next(b for n_, b in rows if n_ == "steady-high-load-a")["duration_s"]
            t_warm = min(t_cli[1:])
            print(f"cold CLI process `orbiter replay` (default bag, interpreter start to exit): {t_warm:.2f} s "
                  f"= {dur / t_warm:.2f}x real time with the design tables cached on disk "
                  f"(orbiter_ros.model.cache); {t_cli[0]:.2f} s the first time (empty cache)")
            print(f"replay_cli_s: {t_warm:.2f}")
            print(f"replay_cli_first_run_s: {t_cli[0]:.2f}")
        nev = sum(len(c.monitor.events) for c in captured)
        for key, what in (("per_message", "rosbags per-message Writer.write"), ("block", "block writer")):
            c = cost[key]
            print(f"results bag write path, {what} ({BAGS[0]} outputs, {nev} contact events): "
                  f"{c['total']:.1f} us/sample (messages {c['messages']:.1f}, events {c['events']:.1f}, "
                  f"open+close {c['open_close']:.1f})")
        print("headline: replay_realtime_factor is the STREAMING LOOP's real-time factor (read + pipeline + "
              "results bag + .rrd + report) on the slowest bundled bag; set-up and plots are one-time costs "
              "reported separately (replay_end_to_end_realtime_factor)")
        print(f"replay_realtime_factor: {slow[1]['stream_realtime_factor']:.2f}")
        slow_seq = min(seq, key=lambda r: r[1]["stream_realtime_factor"])
        print(f"replay_sequential_realtime_factor: {slow_seq[1]['stream_realtime_factor']:.2f}")
        print("the same bag with no output written (no results bag, .rrd or report: reading + ingest + dynamics + "
              "monitor only):")
        print(f"replay_no_outputs_realtime_factor: {bare:.2f}")
        print(f"replay_slowest_bag: {slow[0]}")
        dyn_long = steady["timings"]["pipeline_cpu_s"] / steady["samples"] * 1e6
        print(f"steady state: one replay of {STEADY_S:.0f} s of rig data (steady-high-load-a's 2 s tiled), whole "
              f"pipeline ({us_long:.1f} us/sample; dynamics thread {dyn_long:.1f} us/sample of CPU), and what the "
              "slowest bag's loop takes beyond that rate (fixed per-replay costs: pipeline start and drain, closing "
              "the results bag and the .rrd, Rerun's per-entity cost per logged batch):")
        print(f"replay_steady_realtime_factor: {steady['stream_realtime_factor']:.2f}")
        print(f"replay_fixed_cost_ms: {fixed_ms:.1f}")
        print(f"replay_end_to_end_realtime_factor: {slow_e2e[1]['realtime_factor']:.2f}")
        print(f"replay_results_bag_us_per_sample: {cost['block']['total']:.2f}")
        stm, sn = slow[1]["timings"], slow[1]["samples"]
        print("CPU time per sample of the slowest bag's loop (time.thread_time: what each thread computes, "
              "unaffected by waiting or by other work on the machine):")
        print(f"replay_thread_cpu_us_per_sample: {stm['stream_cpu_s'] / sn * 1e6:.1f}")
        print(f"dynamics_thread_cpu_us_per_sample: {stm['pipeline_cpu_s'] / sn * 1e6:.1f}")
        print("the most the loop could reach on this machine with everything else free and overlapped: the slowest "
              "bag's data duration / its dynamics thread's CPU time (the solver calls are serial in time):")
        print(f"replay_dynamics_bound_realtime_factor: {slow[1]['duration_s'] / stm['pipeline_cpu_s']:.2f}")
        print(f"replay_peak_rss_mb: {rss_mb():.0f}")
        print("target: replay_realtime_factor >= 50 (SPEC §6)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
