"""Long run: one hour of rig data, generated on the fly (streamed, never stored), replayed offline.

The samples are the bundled ``steady-high-load-a`` bag's first 2160 (exactly 2 s = 120
revolutions at 60 Hz, so it tiles seamlessly) repeated with shifted stamps, chunk by chunk, and
fed as :class:`orbiter_ros.records.RigChunk` s to the same replay path as ``orbiter replay``
(:func:`orbiter_ros.replay.replay` with ``ReplayOptions.rig_chunks``): pipeline, results bag,
``.rrd`` and report. Prints the resident memory (current and peak, MB) at 10 %, 50 % and 100 %
of the run, the throughput and the machine::

    python bench/longrun.py                    # one hour of data (3.9 M samples)
    python bench/longrun.py --duration 600     # ten minutes
    python bench/longrun.py --no-rrd           # without the Rerun recording (to see its share)
    python bench/longrun.py --no-results --no-report   # ... or without the results bag / report
    python bench/longrun.py --no-rrd-footer    # the .rrd without its footer (no in-memory chunk manifest)

Headline figures (``name: value`` lines): ``longrun_rss_mb_10pct``, ``longrun_rss_mb_50pct``,
``longrun_rss_mb_100pct`` (current RSS), ``longrun_peak_rss_mb_*`` (peak so far),
``longrun_samples_per_s``, ``longrun_realtime_factor``. A bench, not a test (not run by make test).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from orbiter_ros import contract
from orbiter_ros.adapters.bag import read_all
from orbiter_ros.cli._common import bundled_bags_dir
from orbiter_ros.model.design import load_design
from orbiter_ros.records import RigChunk
from orbiter_ros.replay import ReplayOptions, replay

PERIOD = 2160  # samples in exactly 2 s of the bundled steady bag


def rss_mb() -> tuple[float, float]:
    """(current, peak) resident set size of this process (MB)."""
    with open("/proc/self/statm") as f:
        cur = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e6  # KiB on Linux
    return cur, peak


def rig_stream(n_samples: int, chunk: int) -> Iterator[RigChunk]:
    """The bundled steady bag's first 2 s, tiled to ``n_samples``, as RigChunks of ``chunk`` samples."""
    c = read_all(bundled_bags_dir() / "steady-high-load-a")
    st0 = c.stamp_ns[:PERIOD] - c.stamp_ns[0]
    th, om = c.crank_rad[:PERIOD], c.omega_rad_s[:PERIOD]
    pn, pr = c.names[contract.PRESSURES_TOPIC], c.position[contract.PRESSURES_TOPIC][:PERIOD]
    qn, qr = c.names[contract.PROBES_TOPIC], c.position[contract.PROBES_TOPIC][:PERIOD]
    t0 = int(c.stamp_ns[0])
    for a in range(0, n_samples, chunk):
        k = np.arange(a, min(a + chunk, n_samples))
        rep, i = np.divmod(k, PERIOD)
        rel = rep * 2_000_000_000 + st0[i]
        yield RigChunk((t0 + rel).astype(np.int64), rel.astype(np.float64) * 1e-9, th[i], om[i], pn, pr[i], qn, qr[i])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds of rig data (default 3600)")
    ap.add_argument("--chunk", type=int, default=4096, help="samples per chunk (default 4096, as orbiter replay)")
    ap.add_argument("--no-rrd", action="store_true", help="do not write the Rerun recording")
    ap.add_argument("--no-rrd-footer", action="store_true",
                    help="write the .rrd without its footer (Rerun keeps the footer's chunk manifest in memory)")
    ap.add_argument("--no-results", action="store_true", help="do not write the results bag")
    ap.add_argument("--no-report", action="store_true", help="no report (summary statistics, plots)")
    ap.add_argument("--out", default=None, help="output directory (default: a temporary one, removed)")
    args = ap.parse_args(argv)
    n = round(args.duration * contract.SAMPLE_RATE_HZ)
    marks = {10: n // 10, 50: n // 2, 100: n}
    seen: dict[int, tuple[float, float, float]] = {}
    state: dict[str, Any] = {"done": 0, "t0": time.perf_counter(), "next": 0.0}

    def on_chunk(res: Any) -> None:
        state["done"] += len(res.rig)
        done, wall = state["done"], time.perf_counter() - state["t0"]
        for pct, k in marks.items():
            if pct not in seen and done >= k:
                seen[pct] = (*rss_mb(), wall)
        if done / n >= state["next"]:
            cur, peak = rss_mb()
            print(f"  {100 * done / n:5.1f} %  {done:9d} samples  {wall:7.1f} s  rss {cur:7.1f} MB  peak "
                  f"{peak:7.1f} MB", file=sys.stderr, flush=True)
            state["next"] += 0.05

    if args.no_rrd_footer:  # the replay has no option for it: give RerunLogger the keyword here
        import functools

        from orbiter_ros.adapters import rerun_log

        rerun_log.RerunLogger.__init__ = functools.partialmethod(  # type: ignore[method-assign,assignment]
            rerun_log.RerunLogger.__init__, write_footer=False)
    design = load_design()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "longrun"
        cur0, peak0 = rss_mb()
        opts = ReplayOptions(out_dir=out, rrd=not args.no_rrd, results_bag=not args.no_results,
                             report=not args.no_report, progress=False, chunk_samples=args.chunk,
                             on_chunk=on_chunk, rig_chunks=rig_stream(n, args.chunk), total_samples=n)
        t0 = time.perf_counter()
        s = replay(Path("synthetic-longrun"), design, opts)
        wall = time.perf_counter() - t0
        sizes = {p.name: sum(f.stat().st_size for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file())
                 for p in (out / "results", out / "recording.rrd") if p.exists()}
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, {platform.system()} {platform.release()}")
    print(f"data: {n} samples = {n / contract.SAMPLE_RATE_HZ:.0f} s of rig data at {contract.SAMPLE_RATE_HZ:g} Hz "
          f"(bundled steady-high-load-a tiled), chunks of {args.chunk}; rrd {'off' if args.no_rrd else 'on'}, "
          f"results bag {'off' if args.no_results else 'on'}, report {'off' if args.no_report else 'on'}"
          f"{', rrd footer off' if args.no_rrd_footer else ''}")
    print(f"longrun_rss_mb_start: {cur0:.1f}")
    for pct in (10, 50, 100):
        cur, peak, _w = seen.get(pct, (float("nan"),) * 3)
        print(f"longrun_rss_mb_{pct}pct: {cur:.1f}")
    for pct in (10, 50, 100):
        cur, peak, _w = seen.get(pct, (float("nan"),) * 3)
        print(f"longrun_peak_rss_mb_{pct}pct: {peak:.1f}")
    cur_end, peak_end = rss_mb()
    print(f"longrun_rss_mb_after_close: {cur_end:.1f}")
    print(f"longrun_peak_rss_mb_end: {peak_end:.1f}")
    print(f"longrun_samples: {s['samples']}")
    print(f"longrun_wall_s: {wall:.1f}")
    print(f"longrun_samples_per_s: {s['samples'] / wall:.0f}")
    print(f"longrun_realtime_factor: {s['duration_s'] / wall:.2f}")
    for name, b in sizes.items():
        print(f"longrun_{name.replace('.', '_')}_mb: {b / 1e6:.1f}")
    del peak0
    return 0


if __name__ == "__main__":
    sys.exit(main())
