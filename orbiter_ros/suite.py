"""Start the node suite (pressure_ingest, dynamics, monitor, bag_replay) as separate processes.

There is no ``ros2 launch`` here (ROS 2 comes as wheels without the launch system), so this is
a small launcher: it starts each node in its own process (``python -m orbiter_ros.nodes.X
--ros-args ...``) on one ROS domain, waits for the replayer to finish, stops the others with
SIGINT, and returns the replayer's JSON summary. ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
keeps DDS discovery on this machine.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orbiter_ros.errors import OrbiterError

NODES = ("pressure_ingest", "dynamics", "monitor")
START_GATE_ENV = "ORBITER_START_GATE"
"""Set in a node's environment to the process id of the suite that starts it (:func:`gated_popen`): the node, when
its parent is that process, loads its kernels, then waits for :data:`GATE_GO` on stdin before it joins the ROS
domain (:func:`orbiter_ros.nodes._base.at_start_gate`; stdin's end without it: exit 0). Inherited by anything else
(exported in a shell, a node started by a script the suite started), it is ignored."""
GATE_GO = "go"


def default_params_file() -> Path | None:
    """The bundled config/nodes.yaml, if found."""
    from orbiter_ros.model.design import config_path

    try:
        return config_path("nodes.yaml")
    except OrbiterError:
        return None


@dataclass
class SuiteProcess:
    """One node process and its log file."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path


@dataclass
class Suite:
    """The running processing nodes (without the replayer)."""

    procs: list[SuiteProcess] = field(default_factory=list)
    env: dict[str, str] = field(default_factory=dict)

    def alive(self) -> dict[str, bool]:
        return {p.name: p.proc.poll() is None for p in self.procs}

    def release(self) -> None:
        """Let every node held at its start gate go on (:func:`start_nodes`' ``gated``)."""
        for p in self.procs:
            release_gate(p.proc)

    def stop(self, timeout_s: float = 10.0) -> dict[str, int | None]:
        for p in self.procs:
            if held_at_gate(p.proc):
                drop_held(p.proc)
            elif p.proc.poll() is None:
                p.proc.send_signal(signal.SIGINT)
        t_end = time.monotonic() + timeout_s
        for p in self.procs:
            try:
                p.proc.wait(max(0.1, t_end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.proc.kill()
                p.proc.wait()
        return {p.name: p.proc.returncode for p in self.procs}


MAX_DOMAIN_ID = 232
"""The largest ROS domain id Fast DDS accepts (its ports would pass 65535 above it; ids up to 101 also keep them
out of Linux's ephemeral port range)."""


def domain_id_error(value: str | None) -> str | None:
    """What is wrong with a ``ROS_DOMAIN_ID`` value (``None`` or empty: unset, fine), or ``None``."""
    if value is None or value.strip() == "":
        return None
    try:
        d = int(value)
    except ValueError:
        return f"ROS_DOMAIN_ID={value!r} is not an integer (0-{MAX_DOMAIN_ID}; 0-101 avoid ephemeral ports)"
    if not 0 <= d <= MAX_DOMAIN_ID:
        return f"ROS_DOMAIN_ID={d} is out of range 0-{MAX_DOMAIN_ID} (Fast DDS's ports; 0-101 avoid ephemeral ports)"
    return None


def ros_env(domain_id: int | None = None) -> dict[str, str]:
    """Environment for the node processes: one ROS domain, discovery on localhost only."""
    env = dict(os.environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    err = domain_id_error(env.get("ROS_DOMAIN_ID"))
    if err is not None:
        raise OrbiterError(err)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    return env


def node_cmd(name: str, params: dict[str, Any], params_file: Path | None = None) -> list[str]:
    """The command line of one node: the parameter file (default config/nodes.yaml), then overrides."""
    cmd = [sys.executable, "-m", f"orbiter_ros.nodes.{name}", "--ros-args"]
    pf = params_file if params_file is not None else default_params_file()
    if pf is not None:
        cmd += ["--params-file", str(pf)]
    for k, v in params.items():
        val = ("true" if v else "false") if isinstance(v, bool) else str(v)
        cmd += ["-p", f"{k}:={val if val else chr(39) * 2}"]  # '' is YAML for an empty string
    return cmd


def shared_domain(what: str, domain_id: str | None = None) -> str:
    """The error for a replay whose ROS domain (``domain_id``, default ``ROS_DOMAIN_ID``) another orbiter suite,
    replayer or live rig shares (``what``: how it showed): their samples would mix, and every figure of both runs
    would be wrong."""
    dom = (domain_id if domain_id is not None else os.environ.get("ROS_DOMAIN_ID", "")) or "0"
    return (f"ROS domain {dom} is shared: {what}. Another orbiter suite, bag_replay or a live rig is on it, and "
            "their samples would mix; give this run a ROS domain of its own (e.g. ROS_DOMAIN_ID=7 orbiter suite ...)"
            ", or, if the other was a run just killed with SIGKILL, wait 20 s (Fast DDS's lease) for it to go")


_PROBE = """
import sys, time
import rclpy
from rclpy.node import Node
rclpy.init()
n = Node("orbiter_suite_probe")
t_end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < t_end:
    rclpy.spin_once(n, timeout_sec=0.1)
names = sorted(set(n.get_node_names()) & set(sys.argv[2].split(",")))
topics = sorted(t for t in sys.argv[3].split(",") if n.count_publishers(t) > 0)
print(",".join(names) + ";" + ",".join(topics))
"""


DOMAIN_PROBE_S = 3.0
"""How long ``orbiter suite`` looks at its ROS domain before starting a node: Fast DDS participants announce
themselves every 3 s, and a new one took up to 2.4 s to see one that was there first (26 of 60 tries took more
than 0.3 s; with 1.5 s, CI once missed a publisher). Missing it would start nodes that take the other run's
samples and answer it, spoiling that run too (its replayer then stops with the shared-domain error)."""


class DomainProbe:
    """What is already on the ROS domain of ``env`` that would mix with a replay (another suite's nodes, a replayer
    or a live rig publishing the rig topics), after ``wait_s`` of discovery: a probe node in a process of its own
    (this process may hold rclpy contexts of its own), started at once, so that the nodes can start (held at their
    gate, :data:`START_GATE_ENV`) while it looks; :meth:`result` waits for its answer. A context manager: the probe
    is stopped at the end of the block if it is still looking (an error before the nodes started)."""

    def __init__(self, env: dict[str, str], wait_s: float = DOMAIN_PROBE_S) -> None:
        from orbiter_ros.contract import CHAMBER_PRESSURES_TOPIC, CRANK_TOPIC, PRESSURES_TOPIC
        from orbiter_ros.outputs import WOBBLE_TOPIC

        ours = (*NODES, "bag_replay", "orbiter_nodes")
        topics = (CRANK_TOPIC, PRESSURES_TOPIC, CHAMBER_PRESSURES_TOPIC, WOBBLE_TOPIC)
        self.proc = subprocess.Popen([sys.executable, "-c", _PROBE, str(wait_s), ",".join(ours), ",".join(topics)],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env)

    def result(self, timeout_s: float = 60.0) -> str | None:
        """What the probe found (e.g. ``node(s) dynamics and publishers on /rig/crank``), None if nothing."""
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.close()
            return None  # the probe itself failed: the replayer's own check still stands
        if self.proc.returncode != 0 or ";" not in out:
            return None  # idem
        names, pubs = out.strip().rsplit("\n", 1)[-1].split(";")
        found = ([f"node(s) {names}"] if names else []) + ([f"publishers on {pubs}"] if pubs else [])
        return " and ".join(found) or None

    def done(self) -> bool:
        """Whether the probe has ended its look."""
        return self.proc.poll() is not None

    def close(self) -> None:
        """Stop the probe if it is still looking (nothing after :meth:`result`)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()

    def __enter__(self) -> DomainProbe:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def processes_on_domain(domain: int, needle: bytes) -> list[int]:
    """The process ids (Linux ``/proc``) with ``needle`` in their command line and ``ROS_DOMAIN_ID=domain`` in their
    environment: what a run on that domain has left running (``b"orbiter_ros.nodes."``, the probe's
    ``b"orbiter_suite_probe"``; the tests and ``bench/ros_replay.py`` check it)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd, env = (d / "cmdline").read_bytes(), (d / "environ").read_bytes().split(b"\0")
            except OSError:  # gone meanwhile, or not ours to read
                continue
            if needle in cmd and f"ROS_DOMAIN_ID={domain}".encode() in env:
                found.append(int(d.name))
    return found


def gated_popen(cmd: list[str], log: Any, env: dict[str, str]) -> subprocess.Popen[bytes]:
    """Start node ``cmd`` held at its start gate (:data:`START_GATE_ENV`); :func:`release_gate` lets it go on."""
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
                            env={**env, START_GATE_ENV: str(os.getpid())})


def held_at_gate(proc: subprocess.Popen[bytes]) -> bool:
    """Whether ``proc`` was started at its gate (:func:`gated_popen`) and not released yet."""
    return proc.stdin is not None and not proc.stdin.closed


def release_gate(proc: subprocess.Popen[bytes], go: bool = True) -> None:
    """Let a node held at its start gate go on (``go``), or end its stdin without a go (it exits 0). Nothing for a
    node started without a gate, or already released."""
    if not held_at_gate(proc) or proc.stdin is None:
        return
    try:
        if go:
            proc.stdin.write(f"{GATE_GO}\n".encode())
        proc.stdin.close()
    except BrokenPipeError:  # it has exited already (its exit code says why)
        pass


def drop_held(proc: subprocess.Popen[bytes]) -> None:
    """End a node still held at its start gate: it has not joined the domain, so SIGTERM at once (its stdin's end
    alone would wait for its kernels to load: up to ~1.5 s more of a Ctrl-C or a refused run)."""
    release_gate(proc, go=False)
    with contextlib.suppress(OSError):  # gone already
        proc.terminate()


def start_nodes(log_dir: Path, design_file: str = "", use_probes: bool = True, domain_id: int | None = None,
                monitor_params: dict[str, Any] | None = None, nodes: tuple[str, ...] = NODES,
                node_params: dict[str, Any] | None = None, gated: bool = False) -> Suite:
    """Start the processing nodes; their stdout/stderr go to ``log_dir/<node>.log``. ``gated``: each loads its
    kernels, then waits at its start gate for :meth:`Suite.release` before it joins the domain."""
    log_dir.mkdir(parents=True, exist_ok=True)
    env = ros_env(domain_id)
    suite = Suite(env=env)
    for name in nodes:
        params: dict[str, Any] = {"design_file": design_file, **(node_params or {})}
        if name in ("monitor", "composed"):
            params["use_probes"] = use_probes
            params.update(monitor_params or {})
        log = log_dir / f"{name}.log"
        f = log.open("wb")
        proc = gated_popen(node_cmd(name, params), f, env) if gated else subprocess.Popen(
            node_cmd(name, params), stdout=f, stderr=subprocess.STDOUT, env=env)
        suite.procs.append(SuiteProcess(name, proc, log))
    return suite


def node_stats(suite: Suite) -> dict[str, Any]:
    """The CPU reports (``orbiter-stats: {json}``) the stopped nodes printed in their logs, by node name."""
    from orbiter_ros.nodes._ros import STATS_PREFIX

    out: dict[str, Any] = {}
    for p in suite.procs:
        for line in p.log.read_text(errors="replace").splitlines():
            if line.startswith(STATS_PREFIX):
                rep = json.loads(line[len(STATS_PREFIX):])
                out[str(rep.pop("node", p.name))] = rep
    return out


PROGRESS_POLL_S = 0.25
"""How often (s) :func:`run_replay` looks at bag_replay's progress file."""


def _report_progress(path: Path, progress: Callable[[dict[str, int]], None]) -> None:
    """bag_replay's progress file to ``progress`` (``{}`` if it is not there yet)."""
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):  # not written yet: the replay has not begun
        d = {}
    progress(d)


REPLAY_ERROR = "bag_replay: error: "
"""How bag_replay's one-line error starts (its log, stderr)."""


def _interrupt(proc: subprocess.Popen[bytes], wait_s: float = 10.0) -> None:
    """SIGINT to ``proc`` if it runs, as a Ctrl-C; killed if it has not exited after ``wait_s``."""
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _wait_for_replayer(rp: subprocess.Popen[bytes], suite: Suite, timeout_s: float,
                       progress: Callable[[dict[str, int]], None] | None, progress_file: Path) -> list[SuiteProcess]:
    """Until bag_replay ``rp`` exits (its progress to ``progress`` meanwhile); stopped early if a node of ``suite``
    exits (returned: the nodes that did) or after ``timeout_s``."""
    t_end = time.monotonic() + timeout_s
    t_progress = 0.0
    while rp.poll() is None:
        if progress is not None and time.monotonic() - t_progress > PROGRESS_POLL_S:
            t_progress = time.monotonic()
            _report_progress(progress_file, progress)
        died = [p for p in suite.procs if p.proc.poll() is not None]
        if died or time.monotonic() > t_end:
            _interrupt(rp)
            return died
        time.sleep(0.05)
    return []


def run_replay(bag: Path, out_dir: Path, rate: float = 0.0, design_file: str = "", window: int = 200,
               domain_id: int | None = None, record: bool = True, timeout_s: float = 1800.0,
               extra_replay_params: dict[str, Any] | None = None,
               node_params: dict[str, Any] | None = None, composed: bool = False,
               monitor_params: dict[str, Any] | None = None,
               progress: Callable[[dict[str, int]], None] | None = None,
               domain_probe_s: float = DOMAIN_PROBE_S, probe: DomainProbe | None = None) -> dict[str, Any]:
    """Start the suite, replay ``bag`` through it, stop it; returns the replayer's summary.

    The results bag goes to ``out_dir/results`` (when ``record``), node logs to ``out_dir/logs``.
    ``composed``: the three processing nodes in one process (``orbiter_ros.nodes.composed``). ``node_params`` go
    to every processing node, ``monitor_params`` to the monitor only (e.g. ``{"rerun": "live.rrd"}``).
    ``progress`` is called about every 0.25 s with bag_replay's progress (``total``, ``published``, ``done``,
    ``lost``, ``late`` samples; ``{}`` before the replay has begun), and once at its end.
    ``domain_probe_s``: how long to look at the ROS domain for another suite, replayer or rig before any node of
    this run joins it (:class:`DomainProbe`, started at once; the nodes start meanwhile, held at their gates); 0: no
    look, for a domain known to be this run's own (a test's). ``probe``: one the caller started earlier (its own
    context manager stops it), instead, unless it has ended already (its answer would be old: a new one looks).
    """
    from orbiter_ros.adapters.bag import bag_summary, pressure_source, replay_topics
    from orbiter_ros.contract import CHAMBER_PRESSURES_TOPIC, PRESSURES_TOPIC, PROBES_TOPIC

    summ = bag_summary(bag)
    replay_topics(summ, bag)  # a topic missing or of another type: refused now, as offline, not after the nodes start
    # the pressures the ingest node reads: as offline, /rig/pressures if the bag has them, else /rig/chamber_pressures
    node_params = {"source": pressure_source(summ, bag), **(node_params or {})}
    if monitor_params and monitor_params.get("rerun") and "rerun_pressures_topic" not in monitor_params:
        # the monitor's Rerun log shows the pressures the bag has (pairing with an absent topic would stall it)
        p_topic = next((t for t in (PRESSURES_TOPIC, CHAMBER_PRESSURES_TOPIC) if t in summ.topics), "")
        monitor_params = {**monitor_params, "rerun_pressures_topic": p_topic}
    out_dir.mkdir(parents=True, exist_ok=True)
    results = out_dir / "results"
    if record and results.exists():
        raise OrbiterError(f"{results} exists already; not overwriting (choose another --out)")
    if probe is not None and probe.done():  # its answer would be old (a compile took longer than its look): again
        probe = None
    own_probe = probe is None and domain_probe_s > 0
    if own_probe:  # its look overlaps the nodes' start-ups
        probe = DomainProbe(ros_env(domain_id), domain_probe_s)
    logs_existed = (out_dir / "logs").exists()
    try:
        suite = start_nodes(out_dir / "logs", design_file, PROBES_TOPIC in summ.topics, domain_id,
                            monitor_params=monitor_params, node_params=node_params,
                            nodes=("composed",) if composed else NODES, gated=True)
    except BaseException:
        if own_probe and probe is not None:
            probe.close()
        raise
    summary_file = out_dir / "suite_summary.json"
    params: dict[str, Any] = {"bag": str(bag), "rate": rate, "window": window, "summary_file": str(summary_file),
                              "record": str(results) if record else "", "expect_nodes": ",".join(NODES)}
    progress_file = out_dir / "logs" / "bag_replay.progress.json"
    if progress is not None:
        params["progress_file"] = str(progress_file)
    if probe is not None:  # a run there before: the probe has just looked for one as long; bag_replay, started at
        params["discovery_s"] = 0.0  # its end, would wait another announcement period before its first look
    params.update(extra_replay_params or {})
    log = (out_dir / "logs" / "bag_replay.log").open("wb")
    died: list[SuiteProcess] = []
    rp: subprocess.Popen[bytes] | None = None
    busy: str | None = None
    try:
        rp = gated_popen(node_cmd("bag_replay", params), log, suite.env)
        # the probe's answer before any node of this run joins the domain to mix with it
        if probe is None or (busy := probe.result()) is None:
            suite.release()
            release_gate(rp)
            died = _wait_for_replayer(rp, suite, timeout_s, progress, progress_file)
    finally:
        if own_probe and probe is not None:
            probe.close()
        if rp is not None and held_at_gate(rp):  # the domain is another run's, or a Ctrl-C during the look
            drop_held(rp)
            with contextlib.suppress(subprocess.TimeoutExpired):
                rp.wait(10)
        if rp is not None:  # interrupted here (a Ctrl-C reaches bag_replay too, a kill does not): it stops as on a
            _interrupt(rp)  # Ctrl-C, its results bag closed
        alive_before_stop = suite.alive()
        codes = suite.stop()
        log.close()
        if progress is not None:
            _report_progress(progress_file, progress)
            progress_file.unlink(missing_ok=True)
    if busy is not None:  # no node of this run joined the domain: nothing of it is kept (a run again needs no --force)
        if not logs_existed:
            shutil.rmtree(out_dir / "logs", ignore_errors=True)
        raise OrbiterError(shared_domain(busy, suite.env.get("ROS_DOMAIN_ID")))
    if died:
        p = died[0]
        tail = p.log.read_text(errors="replace")[-2000:]
        raise OrbiterError(f"node {p.name} exited with code {p.proc.returncode} during the replay; log tail:\n{tail}")
    if rp.returncode != 0 or not summary_file.exists():
        text = (out_dir / "logs" / "bag_replay.log").read_text(errors="replace")
        said = [ln.removeprefix(REPLAY_ERROR) for ln in text.splitlines() if ln.startswith(REPLAY_ERROR)]
        if rp.returncode == 2 and said:  # bag_replay's own one-line error (bad data, a damaged bag, a shared domain)
            raise OrbiterError(f"bag_replay failed (exit 2): {said[-1]} (node logs: {out_dir / 'logs'})")
        raise OrbiterError(f"bag_replay failed (exit {rp.returncode}); log tail:\n{text[-2000:]}")
    summary: dict[str, Any] = json.loads(summary_file.read_text())
    summary["design_file"] = design_file or "(the bundled reference design)"
    summary["node_cpu"] = node_stats(suite)
    summary["nodes_alive_at_end"] = alive_before_stop
    summary["node_exit_codes"] = codes
    summary_file.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")  # the nodes' part too
    return summary
