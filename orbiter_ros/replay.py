"""The offline replay: a rig bag through the pipeline in one process, no DDS.

Streams the bag in chunks (memory bounded by the chunk size, not the bag length) through
:class:`orbiter_ros.pipeline.Pipeline` and writes, to the output directory:

- ``results/``: the results bag (MCAP) with the node suite's output topics;
- ``recording.rrd``: the Rerun recording (and/or a live viewer);
- ``summary.json``, ``pressures.png``, ``loads.png``, ``wobble.png``, ``revolutions.png``, ``orders.png``
  (``startup.png`` for a start-up): the report.

Threaded (the default): only the solver call of the dynamics stage — compiled, it releases the GIL —
runs on a worker thread (:meth:`~orbiter_ros.pipeline.DynamicsStage.run`), so the worker never waits for
the GIL; the calling thread reads the next chunk, checks it, runs ingest and prepares the solver's input
(:meth:`~orbiter_ros.pipeline.Pipeline.front`, :meth:`~orbiter_ros.pipeline.DynamicsStage.prepare`),
then unpacks the previous chunk's states, runs the monitor on them
(:meth:`~orbiter_ros.pipeline.Pipeline.back`) and writes its outputs. At most :data:`IN_FLIGHT` chunks are in
flight (memory stays bounded) and the outputs are those of the sequential path (``ReplayOptions.threaded=False``)
byte for byte.

SIGINT/SIGTERM stop it at the next chunk boundary (the chunks already in flight are finished and
written); everything written so far is closed properly (a readable results bag and ``.rrd`` up to
the last processed sample) and the summary says where it stopped.

Timing (``summary["timings"]``, wall-clock s): ``setup_s`` (opening the bag, building the
pipeline: LoadModel tables, TransducerMap, static equilibrium set-up; the sinks), ``stream_s``
(the streaming loop's wall-clock time, including closing the results bag and flushing the
``.rrd``) and ``plots_s`` (the PNGs). The loop's parts on the calling thread: ``read_s``,
``wait_s`` (waiting for the solver on the worker thread: the part of it not overlapped),
``pipeline_main_s`` (checks, ingest, the solver's input and output, monitor; the solver too when
sequential), ``results_bag_s``, ``rerun_s``, ``report_s`` (their sum is at most ``stream_s``);
``pipeline_s`` is the solver calls' own time (overlapped with the others when threaded). CPU time (s,
``time.thread_time``, unaffected by other work on the machine): ``stream_cpu_s`` of the calling thread
over the loop (without its set-up at the first chunk), ``pipeline_cpu_s`` of the solver calls.
``stream_realtime_factor`` = data duration / ``stream_s``; ``realtime_factor`` = data duration /
``run_time_s`` (end to end inside :func:`replay`; the process's imports are not in it). In a fresh
process numba's cache loads (~0.4 s, the first one ~0.3 s) are in ``setup_s``: the bag reader's scan and the
pipeline's stages are run once on dummy input before the loop's clock counts.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from orbiter_ros.errors import InputDataError, OrbiterError
from orbiter_ros.model.design import Design, design_fingerprint, design_record

if TYPE_CHECKING:
    from orbiter_ros.report import PlotWorker


@dataclass
class ReplayOptions:
    """What to write and show."""

    out_dir: Path
    rrd: bool = True
    spawn: bool = False
    connect_url: str | None = None
    report: bool = True
    results_bag: bool = True
    rrd_every: int = 1
    """The Rerun recording (and viewer) gets every ``rrd_every``-th sample of the per-sample signals (run-wide sample
    index ``% rrd_every == 0``); contact-state changes and events are logged exactly (``RerunLogger.decimate``)."""
    chunk_samples: int = 512
    """Samples per chunk through the pipeline (memory and the output latency scale with it)."""
    threaded: bool = True
    """Run the solver calls (compiled, they release the GIL) on a worker thread while this thread reads, checks,
    runs ingest and the monitor and writes the outputs (``IN_FLIGHT`` chunks at most); the outputs are those of
    the sequential path (``threaded=False``), byte for byte."""
    progress: bool = True
    scheme: str | None = None
    max_samples: int = 0
    on_chunk: Callable[[Any], None] | None = None
    extra_summary: dict[str, Any] = field(default_factory=dict)
    rig_chunks: Iterable[Any] | None = None
    """Replay these :class:`orbiter_ros.records.RigChunk` s instead of reading the bag (``bag`` then only
    names the run; e.g. data generated on the fly, ``bench/longrun.py``)."""
    source: str = "transducers"
    """Pressure source of ``rig_chunks``: ``"transducers"`` or ``"chambers"``."""
    total_samples: int = 0
    """Number of samples in ``rig_chunks`` (progress bar only; 0 = unknown)."""
    plots: bool = True
    """Draw the report's plots (:data:`orbiter_ros.report.PLOT_FILES`); False: ``summary.json`` alone (a sweep's
    runs compared in ``runs.csv``/``runs.png`` in a fraction of the time: the plots are most of a short bag's)."""
    plotter: PlotWorker | None = None
    """A second process that draws half of the plots meanwhile (:class:`orbiter_ros.report.PlotWorker`, the
    caller's to start ahead and close; the same files); None: all drawn here."""


class _Stop:
    """SIGINT/SIGTERM → stop at the next chunk boundary (handlers restored afterwards)."""

    def __init__(self) -> None:
        self.signal: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        for s in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(ValueError):  # not in the main thread
                self._old[s] = signal.signal(s, self._handler)
        return self

    def _handler(self, signum: int, _frame: FrameType | None) -> None:
        self.signal = signal.Signals(signum).name

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


def replay(bag: Path, design: Design, opts: ReplayOptions) -> dict[str, Any]:
    """Replay ``bag`` through the pipeline; returns the summary (also written to summary.json).

    SIGINT/SIGTERM stop the reading at the next chunk; one that comes later (the last chunks, the closing of the
    outputs, the plots) does not break them off either: the replay finishes writing and is marked interrupted."""
    with _Stop() as stop:
        return _replay(bag, design, opts, stop)


def _replay(bag: Path, design: Design, opts: ReplayOptions, stop: _Stop) -> dict[str, Any]:
    from orbiter_ros.adapters.bag import RigBagStream
    from orbiter_ros.adapters.results import ResultsBag
    from orbiter_ros.contract import CRANK_TOPIC, probe_channels
    from orbiter_ros.pipeline import Pipeline
    from orbiter_ros.report import PLOT_FILES, SUMMARY_FILE, write_summary

    out = opts.out_dir
    for name in ("results", "recording.rrd"):
        if (out / name).exists():
            raise OrbiterError(f"{out / name} exists already; not overwriting (remove it or choose another --out)")
    for name in (SUMMARY_FILE, *(PLOT_FILES.values() if opts.report else ())):  # found now, not after the whole bag
        if (out / name).is_dir():
            raise OrbiterError(f"{out / name}: is a folder, where the replay writes a file; remove it or choose "
                               "another --out")
    clock = time.perf_counter
    t_wall0 = clock()
    tm = dict.fromkeys(("setup_s", "read_s", "wait_s", "pipeline_s", "pipeline_main_s", "results_bag_s", "rerun_s",
                        "report_s", "plots_s", "stream_cpu_s", "pipeline_cpu_s"), 0.0)
    stream: Iterable[Any]
    if opts.rig_chunks is not None:
        source, stream, n_total = opts.source, opts.rig_chunks, opts.total_samples
    else:
        rs = RigBagStream(bag, source="auto", probes=True, chunk_samples=opts.chunk_samples, validate=False,
                          first_samples=PACE_SAMPLES)  # the pipeline checks the values (and keeps the good prefix)
        source, stream, summ = rs.source, rs, rs.summary  # the index only: which pressure topic, how many samples
        n_total = summ.topics[CRANK_TOPIC].count if CRANK_TOPIC in summ.topics else 0
        rs.warm_up()  # its compiled scan loads in the set-up (numba's first load in a process: ~0.3 s)
    try:  # once the bag opened: a bag that cannot be read leaves no empty output folder behind
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OrbiterError(f"{out}: cannot create the output directory ({e.strerror or e})") from None
    pipe: Pipeline | None = None
    results: ResultsBag | None = None
    rr: Any = None
    acc: Any = None
    acc_batch: list[Any] = []  # pipeline outputs gathered for the report accumulator (one call per batch)
    n_done = 0
    last_stamp = None
    last_t = 0.0
    notes: list[str] = []
    warnings: list[str] = []  # about the outputs (not the data): e.g. a live viewer that never answered
    if (opts.scheme or design.solver.scheme) == "paper":
        from orbiter_ros.model.solver import PAPER_SCHEME_WARNING

        warnings.append(PAPER_SCHEME_WARNING)
    stopped = None
    bar: Any = None
    if opts.progress:
        from tqdm import tqdm

        bar = tqdm(total=n_total, unit="sample", desc=f"replay {bag.name}", leave=False, dynamic_ncols=True)
    tm["setup_s"] = setup0 = clock() - t_wall0
    t_loop0 = clock()
    cpu0 = time.thread_time()
    work: ThreadPoolExecutor | None = None
    switch = sys.getswitchinterval()
    # the chunks in flight, in sample order: (rig, loads, the error of its cut, solver job, solver call)
    outstanding: deque[tuple[Any, Any, InputDataError | None, Any, Future[_SolveOut] | None]] = deque()
    try:
        stop_error: InputDataError | None = None
        read_error: BaseException | None = None
        reading = True
        if opts.threaded:
            work = ThreadPoolExecutor(max_workers=1, thread_name_prefix="orbiter-dynamics")
            sys.setswitchinterval(_SWITCH_INTERVAL_S)
        chunks = iter(_paced(stream, n_total))
        n_read = 0
        while True:
            # 1. read the next chunk and hand it to the pipeline (the worker thread runs it while this
            #    thread writes the outputs of the previous one)
            rig = None
            if reading:
                t0 = clock()
                try:
                    rig = next(chunks, None)
                except OrbiterError as e:  # raised once the chunks read before it are written
                    if pipe is None:
                        raise
                    read_error, rig = e, None
                tm["read_s"] += clock() - t0
                if rig is not None and pipe is None:
                    t0 = clock()
                    c_setup = time.thread_time()
                    probes = rig.probe_names if rig.probes_m is not None else ()
                    if probes and tuple(probes) != probe_channels(design):
                        raise OrbiterError(f"{bag}: /rig/probes channels {', '.join(probes)} do not match the "
                                           f"design's probes {', '.join(probe_channels(design))}")
                    pipe = Pipeline(design, rig.pressure_names, probes, source, opts.scheme)
                    pipe.warm_up()  # the compiled kernels load in the set-up, not in the first chunk's time
                    if opts.results_bag:
                        results = ResultsBag(out / "results", pipe.monitor.has_probes,
                                             {"producer": "orbiter replay", "source_bag": str(bag),
                                              **design_record(design)})
                    rr = _start_rerun(design, opts, rig.pressure_names, probes)
                    acc = _start_report(design, opts, pipe.monitor.events.threshold_N)
                    if bar is not None:  # its rate and time left count from here, not from the set-up (the
                        bar.reset(total=n_total)  # sinks' start: ~1 s here, which read as "53 s left" at 3 %)
                    tm["setup_s"] += clock() - t0
                    cpu0 += time.thread_time() - c_setup  # the loop's CPU time without this set-up
                if rig is not None and opts.max_samples and n_read + len(rig) >= opts.max_samples:
                    rig = rig.slice(0, opts.max_samples - n_read)
                    reading = False
                if rig is None:
                    reading = False
                else:
                    assert pipe is not None
                    n_read += len(rig)
                    # checks, ingest and the solver's input here; the solver call (GIL released) on the worker
                    t0 = clock()
                    cut, loads, cut_error, job = _front(pipe, rig, n_read - len(rig))
                    fut = None
                    if job is not None:
                        fut = (work.submit(_solve, pipe, job) if work is not None
                               else _run_now(_solve, pipe, job))
                    outstanding.append((cut, loads, cut_error, job, fut))
                    if cut_error is not None:  # nothing after the first bad sample is read
                        reading = False
                    tm["pipeline_main_s"] += clock() - t0
            # 2. the oldest chunk in flight: wait for it (while reading, once IN_FLIGHT are in flight), write it
            if not outstanding or (reading and len(outstanding) < (IN_FLIGHT if work is not None else 1)):
                if not outstanding:
                    break
                continue
            rig, loads, stop_error, job, fut = outstanding.popleft()
            if fut is None:  # a chunk bad from its first sample: the chunks before it are written
                assert stop_error is not None
                raise stop_error
            if not fut.done():
                # the dynamics are still busy: log part of what the Rerun and report batches gather now (work
                # done while waiting; at the end of the bag all of it, which would otherwise come after the
                # dynamics). Not logged merely because the last chunk is read: a bag shorter than
                # RERUN_BATCH_SAMPLES then goes out as one batch at the close, not two (Rerun's cost is per
                # entity and logged batch, ~28 entities at ~0.45 ms of CPU each; interleaved A/B, fastest of
                # 12 replays: 65.3 -> 59.6 ms on steady-high-load-b, 62.1 -> 58.0 on a, 76.9 -> 76.0 on startup).
                t0 = clock()
                if rr is not None and rr.gathered_samples >= (RERUN_IDLE_SAMPLES if reading else 1):
                    rr.log_gathered()
                t1 = clock()
                tm["rerun_s"] += t1 - t0
                if acc is not None and _samples(acc_batch) >= (REPORT_IDLE_SAMPLES if reading else 1):
                    _report_add(acc, acc_batch)
                tm["report_s"] += clock() - t1
            t0 = clock()
            packed, t_pipe, c_pipe = fut.result()
            t1 = clock()
            tm["wait_s"] += t1 - t0
            tm["pipeline_s"] += t_pipe
            tm["pipeline_cpu_s"] += c_pipe
            assert pipe is not None
            res = pipe.back(rig, loads, pipe.dynamics.finish(job, packed), job.notes)
            tm["pipeline_main_s"] += clock() - t1
            notes += res.notes
            t1 = clock()
            if results is not None:
                results.write(res.loads, res.state, res.monitor)
            t0 = clock()
            tm["results_bag_s"] += t0 - t1
            if rr is not None:
                rr.log_chunk(res.rig, res.loads, res.state, res.monitor)
            t1 = clock()
            tm["rerun_s"] += t1 - t0
            if acc is not None:
                acc_batch.append(res)
                if _samples(acc_batch) >= REPORT_BATCH_SAMPLES:
                    _report_add(acc, acc_batch)
            tm["report_s"] += clock() - t1
            if opts.on_chunk is not None:
                opts.on_chunk(res)
            n_done += len(res.rig)
            last_stamp, last_t = int(res.rig.stamp_ns[-1]), float(res.rig.t_s[-1])
            if bar is not None:
                bar.update(len(res.rig))
            if stop_error is not None:  # the chunks after it (in flight) are dropped
                raise stop_error
            if stop.signal and reading:  # stop reading; the chunks in flight are written
                stopped = stop.signal
                reading = False
        if read_error is not None:
            raise read_error
        if pipe is not None:
            if acc is not None:
                t0 = clock()
                _report_add(acc, acc_batch)
                tm["report_s"] += clock() - t0
            tail = pipe.finish()
            if tail:
                if results is not None and last_stamp is not None:
                    results.write_events(last_stamp, tail)
                if rr is not None:
                    rr.log_events(tail)
                if acc is not None:
                    acc.add_events(tail)
    except OrbiterError as e:  # bad input mid-bag: say where it stopped; the outputs so far are closed below
        e.args = (f"{e}; stopped after {n_done}" + (f" of {n_total}" if n_total else "") + " samples" + (
            f" (last processed: stamp {last_stamp} ns, t = {last_t:.6f} s); the results bag and recording in "
            f"{out} hold every sample up to there" if last_stamp is not None else "; no sample was processed"),)
        with contextlib.suppress(OSError):
            write_summary(out, {"bag": str(bag), "error": str(e), "samples": n_done, "samples_in_bag": n_total,
                                "last_sample_stamp_ns": last_stamp, "last_sample_t_s": last_t, "notes": notes[:100],
                                "notes_total": len(notes)})
        raise
    except OSError as e:  # the outputs' file system refused (a full disk): which folder, where it stopped
        raise OrbiterError(f"{e.filename or out}: {e.strerror or e} while writing the outputs; stopped after {n_done}"
                           + (f" of {n_total}" if n_total else "") + " samples (the files there are incomplete)"
                           ) from None
    finally:
        # an exception on its way out: the closes below must not replace it (on a full disk they fail too)
        in_flight = sys.exc_info()[1] is not None
        if bar is not None:
            bar.close()
        t_bag, t_rr, w = _close_sinks(work, [f for *_, f in outstanding if f is not None], results, rr,
                                      failing=in_flight)
        if work is not None:
            sys.setswitchinterval(switch)
        if w is not None:
            warnings.append(w)
        tm["rerun_s"] += t_rr
        tm["results_bag_s"] += t_bag
        t_loop = clock() - t_loop0
        tm["stream_cpu_s"] = time.thread_time() - cpu0
    wall = clock() - t_wall0
    if pipe is None:
        raise OrbiterError(f"{bag}: no samples to replay")
    duration = last_t + 1.0 / _rate(n_done, last_t)
    summary: dict[str, Any] = {
        "bag": str(bag), "design": design.name, "design_file": design.source,
        "design_overrides": list(design.overrides), "samples": n_done, "samples_in_bag": n_total,
        "duration_s": duration, "run_time_s": wall, "realtime_factor": duration / wall if wall > 0 else None,
        "interrupted": stopped is not None, "stopped_by": stopped,
        "last_sample_stamp_ns": last_stamp, "last_sample_t_s": last_t,
        "notes": notes[:100], "notes_total": len(notes), "warnings": warnings,
        "outputs": {"results_bag": str(out / "results") if results is not None else None,
                    "recording": str(out / "recording.rrd") if opts.rrd else None},
        **opts.extra_summary,
    }
    if acc is not None:
        summary.update(acc.summary(run_time_s=wall, realtime_factor=summary["realtime_factor"]))
        summary["samples"] = n_done
        if summary["wobble"]["complete_revolutions"] == 0:
            warnings.append(f"the run's {n_done} sample(s) do not make one complete crank revolution: no "
                            "per-revolution statistics (revolutions.png), and the plots show only these samples")
    stream_s = t_loop - (tm["setup_s"] - setup0)  # the loop's wall-clock time, less the set-up at its first chunk
    summary["timings"] = {"stream_s": stream_s, **tm, "total_s": wall}
    summary["stream_realtime_factor"] = duration / stream_s if stream_s > 0 else None
    if acc is not None:  # summary.json (the run time without the plots), then the plots; the run time updated after
        t0 = clock()
        shown = opts.plots and opts.progress and sys.stderr.isatty()  # the bar is gone; the plots take ~1-3 s
        if shown:
            print(f"replay {bag.name}: writing the plots ...", end="\r", file=sys.stderr, flush=True)
        try:
            acc.write(out, plotter=opts.plotter, summary=summary, plots=opts.plots)
        except OSError as e:  # a full disk, or a file refused: the outputs before the plots are complete
            done = [n for n, on in (("the results bag", results is not None), ("the recording", opts.rrd)) if on]
            raise OrbiterError(f"{e.filename or out}: {e.strerror or e} while writing the plots; "
                               f"{', '.join([*done, 'summary.json'])} in {out} are complete") from None
        finally:
            if shown:
                print(" " * (len(bag.name) + 30), end="\r", file=sys.stderr, flush=True)
        tm["plots_s"] = clock() - t0
        wall = clock() - t_wall0
        summary["run_time_s"], summary["realtime_factor"] = wall, duration / wall
        summary["timings"] = {"stream_s": stream_s, **tm, "total_s": wall}
    if stop.signal and not summary["interrupted"]:  # after the last chunk was read: every sample is in
        summary["interrupted"], summary["stopped_by"] = True, stop.signal
    write_summary(out, summary)
    return summary


RERUN_BATCH_SAMPLES = 4096
"""Samples gathered per Rerun logging call (the pipeline's chunks are smaller; Rerun's cost is per call: on
the bundled bag 9.5 µs/sample at 1024, 6.7 at 4096; the gathered chunks hold a few MB)."""
_SWITCH_INTERVAL_S = 1e-4
"""The interpreter's thread switch interval during a threaded replay (default 5 ms): the dynamics thread
takes the GIL back within this after each compiled (GIL-free) solver call."""


RERUN_IDLE_SAMPLES = 4096
"""While the worker thread is busy, a Rerun batch holding at least this many samples is logged early (after the
last chunk is read: any)."""
IN_FLIGHT = 4
"""Chunks in flight at most when threaded (the one the dynamics thread works on and those queued for it): with
4 rather than 2 the dynamics thread does not run dry after the short paced pieces, and the last chunks are read
while it still has work (interleaved A/B: 67.1 -> 64.6 ms on the bundled steady bags, measured while Rerun's
gathered samples were still logged at the end of the read)."""
REPORT_BATCH_SAMPLES = 1024
"""Samples gathered per report-accumulator call (its cost is mostly per call; the gathered outputs are ~0.5 MB)."""
REPORT_IDLE_SAMPLES = 256
"""While the worker thread is busy, a report batch holding at least this many samples is added early."""
PACE_SAMPLES = 64
PACE_LEVELS = 3
"""The replay's first pieces are 64, 128, 256 samples and its last ones 256, 128, 64 (:func:`_paced`; the bag is
read with its first chunks that size): the dynamics thread starts on a short piece, and the replay thread's work on
each of the last pieces (about half the dynamics' per sample) overlaps the dynamics of the next, shorter one, so
little is left after the dynamics end."""


def _samples(batch: list[Any]) -> int:
    return sum(len(r.rig) for r in batch)


def _report_add(acc: Any, batch: list[Any]) -> None:
    """Hand the gathered pipeline outputs to the report accumulator as one chunk, and empty ``batch``."""
    from orbiter_ros.records import concat_chunks

    if batch:
        acc.add(*(concat_chunks([getattr(r, k) for r in batch]) for k in ("rig", "loads", "state", "monitor")))
        batch.clear()


def _paced(stream: Iterable[Any], n_total: int) -> Iterable[Any]:
    """The chunks of ``stream`` cut so that the replay starts with pieces of :data:`PACE_SAMPLES`, twice that,
    ... and ends with pieces of ... twice, once :data:`PACE_SAMPLES` (sample ``n_total`` is the last, when the
    count is right): the cuts at those sample indices; the pipeline's numbers do not depend on the chunking."""
    cuts: set[int] = set()
    c = 0
    for j in range(PACE_LEVELS):
        c += PACE_SAMPLES << j
        cuts.add(c)
        if n_total > 0:
            cuts.add(n_total - c)
    n = 0
    for rig in stream:
        k = len(rig)
        a = 0
        for b in sorted(x - n for x in cuts if n < x < n + k):
            yield rig.slice(a, b)
            a = b
        yield rig.slice(a, k) if a else rig
        n += k


def _front(pipe: Any, rig: Any, n_done_before: int) -> tuple[Any, Any, InputDataError | None, Any]:
    """``pipe.front(rig)`` (checks and ingest) and the dynamics stage's :meth:`prepare` (on the replay thread):
    ``(rig, loads, None, solver job)``. On bad input: the chunk cut before its first bad sample
    (:meth:`Pipeline.split_front`), its loads, the error that stops the replay once that prefix is written
    and its job; ``(None, None, error, None)`` when nothing of the chunk can be used.
    """
    stop_error = None
    try:
        loads = pipe.front(rig)
    except InputDataError:
        good, bad = pipe.split_front(rig)
        if bad is None:
            raise
        first_bad = n_done_before + (len(good) if good is not None else 0)
        stop_error = InputDataError(f"{bad} [sample {first_bad} of the bag]")
        if good is None:
            return None, None, stop_error, None
        rig, loads = good, pipe.front(good)
    try:
        job = pipe.dynamics.prepare(loads)
    except InputDataError as e:  # a load made non-finite from finite inputs: the chunk is not used
        return None, None, InputDataError(f"{e} [in the chunk from sample {n_done_before} of the bag]"), None
    return rig, loads, stop_error, job


_SolveOut = tuple[Any, float, float]


def _solve(pipe: Any, job: Any) -> _SolveOut:
    """The dynamics stage's solver call on ``job`` (on the worker thread; the compiled kernel releases the GIL):
    its packed outputs, the wall-clock and the thread's CPU time taken (s)."""
    t0, c0 = time.perf_counter(), time.thread_time()
    packed = pipe.dynamics.run(job)
    return packed, time.perf_counter() - t0, time.thread_time() - c0


def _run_now(fn: Callable[..., Any], *args: Any) -> Future[Any]:
    """``fn(*args)`` run now, its result or exception in a completed future (the sequential path)."""
    f: Future[Any] = Future()
    try:
        f.set_result(fn(*args))
    except Exception as e:
        f.set_exception(e)
    return f


def _rate(n: int, last_t: float) -> float:
    from orbiter_ros.contract import SAMPLE_RATE_HZ

    return (n - 1) / last_t if n > 1 and last_t > 0 else SAMPLE_RATE_HZ


def _close_sinks(work: ThreadPoolExecutor | None, pending: list[Future[Any]], results: Any, rr: Any,
                 *, failing: bool) -> tuple[float, float, str | None]:
    """Close the results bag and the Rerun recording, both at once, and stop the worker thread.

    The results bag's close (Python: the last chunk's zstd, the summary, ``metadata.yaml``) runs on the worker,
    after a solver call still running there, if any (the solver calls not started, ``pending``, are cancelled),
    while Rerun flushes the ``.rrd`` (its encoder and file writer run outside the GIL). The bag's close is never
    cancelled: a solver call still running when a failing replay got here once left the bag unclosed (a
    ``CancelledError`` traceback). ``failing``: an exception is on its way out, which the closes must not replace
    (on a full disk they fail too), and Rerun gets 2 s, not 30 (a full disk held it 60 s here). Returns the
    seconds spent on the results bag and on Rerun, and Rerun's warning, if any."""
    clock = time.perf_counter
    quiet = contextlib.suppress(OSError) if failing else contextlib.nullcontext()
    t0 = clock()
    closing: Future[None] | None = None
    for f in pending:
        f.cancel()
    if work is not None and results is not None and rr is not None:
        closing = work.submit(results.close)
    elif results is not None:
        with quiet:
            results.close()
    t1 = clock()
    w = rr.close(timeout_s=2.0 if failing else 30.0) if rr is not None else None
    t2 = clock()
    if work is not None:
        work.shutdown(wait=True)  # runs the bag's close, queued behind a solver call, to its end
    if closing is not None:
        with quiet:
            closing.result()
    return (t1 - t0) + (clock() - t2), t2 - t1, w


def _start_rerun(design: Design, opts: ReplayOptions, pressure_names: tuple[str, ...],
                 probe_names: tuple[str, ...]) -> Any:
    if not (opts.rrd or opts.spawn or opts.connect_url):
        return None
    from orbiter_ros.adapters.rerun_log import RerunLogger

    lg = RerunLogger(design, batch_samples=RERUN_BATCH_SAMPLES, decimate=opts.rrd_every)
    lg.start(path=opts.out_dir / "recording.rrd" if opts.rrd else None, spawn=opts.spawn,
             connect_url=opts.connect_url)
    lg.log_static(pressure_names, probe_names)
    return lg


def _start_report(design: Design, opts: ReplayOptions, contact_threshold_N: float) -> Any:
    if not opts.report:
        return None
    from orbiter_ros.report import ReportAccumulator

    return ReportAccumulator(design, contact_threshold_N=contact_threshold_N)


def report_from_results(results: Path, bag: Path, design: Design, out_dir: Path, *,
                        contact_threshold_N: float = 1e-3, run_time_s: float | None = None,
                        plotter: PlotWorker | None = None, chunk_samples: int = 4096) -> dict[str, Any]:
    """The replay's report from a results bag and the rig bag it came from: ``summary.json`` and the plots in
    ``out_dir``, by the same :class:`~orbiter_ros.report.ReportAccumulator` as :func:`replay` (so the node suite's
    outputs give the numbers the offline replay gives). Streaming: ``chunk_samples`` samples at a time.

    The results must hold the rig bag's samples from its first, in order (the node suite's lossless replay, or
    ``orbiter replay``'s results); the first sample whose stamp or crank angle differs is an InputDataError naming
    both. A run cut short (the results end before the bag) is reported over the samples it has. Returns the summary.
    """
    from orbiter_ros.adapters.bag import RigBagStream, bag_summary, results_bag_hint
    from orbiter_ros.adapters.results import RESULTS_TOPICS

    res_summary = bag_summary(results)
    in_results = res_summary.topics
    if missing := [t for t in RESULTS_TOPICS if t not in in_results]:
        swapped = False  # the two bags given the other way round?
        if any(t.startswith("/rig/") for t in in_results):
            with contextlib.suppress(InputDataError, OSError):
                swapped = bool(results_bag_hint(bag_summary(bag).topics))
        raise InputDataError(f"{results}: not a results bag of the node suite's topics: no {', '.join(missing)} (it "
                             f"has {', '.join(sorted(in_results)) or 'no topics'})"
                             + (f"; {bag} is one: the results bag comes first, then the rig bag" if swapped else ""))
    made_with = res_summary.custom_data.get("design_fingerprint")  # (results bags of before session 20: none)
    if made_with and made_with != design_fingerprint(design):
        cd = res_summary.custom_data
        raise InputDataError(f"{results}: computed with the design {cd.get('design', '?')} (fingerprint {made_with}, "
                             f"{cd.get('design_source', 'source not recorded')}), not with the one given "
                             f"({design.name}, fingerprint {design_fingerprint(design)}, "
                             f"{design.source or 'given'}{design.with_overrides}): the report would mix two "
                             "designs; give its design (--config FILE and its --set; orbiter suite --set writes it "
                             "to OUT/design.yaml)")
    rig_stream = RigBagStream(bag, source="auto", chunk_samples=chunk_samples)
    rigs = iter(rig_stream)
    try:
        return _report_from(results, bag, design, out_dir, rig_stream, rigs, contact_threshold_N, run_time_s,
                            plotter, chunk_samples)
    finally:  # the bag closed also when the results are refused (its chunks' generator)
        getattr(rigs, "close", lambda: None)()


def _report_from(results: Path, bag: Path, design: Design, out_dir: Path, rig_stream: Any, rigs: Any,
                 contact_threshold_N: float, run_time_s: float | None, plotter: PlotWorker | None,
                 chunk_samples: int) -> dict[str, Any]:
    """:func:`report_from_results` over the open rig bag ``rigs`` (an iterator of its chunks)."""
    import numpy as np

    from orbiter_ros.adapters.results import iter_results
    from orbiter_ros.records import concat_chunks
    from orbiter_ros.report import ReportAccumulator

    try:
        first = next(rigs)
    except StopIteration:
        raise InputDataError(f"{bag}: no samples") from None
    acc = ReportAccumulator(design, contact_threshold_N=contact_threshold_N)
    assert rig_stream.t0_ns is not None
    pending = [first]
    have = len(first)
    n = 0
    t_last = 0.0
    for loads, state, mon in iter_results(results, rig_stream.t0_ns, design.wrap.phi_ie_rad, chunk_samples):
        while have < len(state):
            nxt = next(rigs, None)
            if nxt is None:
                raise InputDataError(f"{results}: more samples than the rig bag {bag} has ({n + have})")
            pending.append(nxt)
            have += len(nxt)
        rig = concat_chunks(pending) if len(pending) > 1 else pending[0]
        here, rest = rig.slice(0, len(state)), rig.slice(len(state), len(rig))
        if not np.array_equal(here.stamp_ns, state.stamp_ns):
            i = int(np.flatnonzero(here.stamp_ns != state.stamp_ns)[0])
            raise InputDataError(f"{results}: sample {n + i} has stamp {int(state.stamp_ns[i])} ns where the rig bag "
                                 f"{bag} has {int(here.stamp_ns[i])} ns: not the results of this bag, or samples "
                                 "were lost")
        if not np.array_equal(here.crank_rad, state.crank_rad):  # the state carries its sample's crank angle
            i = int(np.flatnonzero(here.crank_rad != state.crank_rad)[0])
            raise InputDataError(f"{results}: sample {n + i} has crank angle {float(state.crank_rad[i])!r} rad where "
                                 f"the rig bag {bag} has {float(here.crank_rad[i])!r} rad: not the results of this "
                                 "bag")
        acc.add(here, loads, state, mon)
        pending, have = ([rest], len(rest)) if len(rest) else ([], 0)
        n += len(state)
        t_last = float(state.t_s[-1])
    if n == 0:
        raise InputDataError(f"{results}: no samples")
    rest_in_bag = have + sum(len(c) for c in rigs)
    duration = t_last + 1.0 / _rate(n, t_last)
    out_dir.mkdir(parents=True, exist_ok=True)
    rtf = duration / run_time_s if run_time_s else None
    summary = {"bag": str(bag), "results_bag": str(results), "design": design.name, "design_file": design.source,
               "design_overrides": list(design.overrides), "samples": n, "samples_in_bag": n + rest_in_bag,
               "duration_s": duration, **acc.summary(run_time_s=run_time_s, realtime_factor=rtf)}
    acc.write(out_dir, plotter=plotter, summary=summary)
    return summary
