"""The compiled kernels: ``orbiter compile`` and the notice while numba compiles (orbiter_ros.kernels).

Real numba caches: a fresh ``NUMBA_CACHE_DIR`` makes a kernel compile (a cache miss, reported), and a second
process with the same directory loads it (a hit, silent).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from orbiter_ros.kernels import NOTICE

ORBITER = [sys.executable, "-m", "orbiter_ros"]

_ONE_KERNEL = """
import json
from orbiter_ros.kernels import compile_notice, kernel_stats
from orbiter_ros.adapters.results import warm_up_cdr
said = []
with compile_notice(said.append) as n:
    warm_up_cdr()
st = {s.name: [s.cache_hits, s.cache_misses, s.cache_path] for s in kernel_stats()}
print(json.dumps({"said": said, "compiled": [k for k, _ in n.compiled], "stats": st}))
"""


def _run_one(cache: Path) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    p = subprocess.run([sys.executable, "-c", _ONE_KERNEL], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_notice_on_a_cache_miss_only(tmp_path: Path) -> None:
    cache = tmp_path / "numba-cache"
    first = _run_one(cache)
    name = "adapters._cdr.status_bytes"
    assert first["said"][0] == NOTICE
    assert first["said"][1] == f"  compiling {name} ..."
    assert first["said"][-1].startswith("compiled 1 kernel(s) in ") and len(first["said"]) == 3
    assert first["compiled"] == [name]
    hits, misses, path = first["stats"][name]
    assert (hits, misses) == (0, 1) and Path(path).is_relative_to(cache)
    assert any(cache.rglob("*status_bytes*.nbc"))  # numba wrote it where it was told
    second = _run_one(cache)
    assert second["said"] == [] and second["compiled"] == []
    assert second["stats"][name][:2] == [1, 0]


def test_orbiter_compile_lists_the_kernels() -> None:
    runs = [subprocess.run([*ORBITER, "compile"], capture_output=True, text=True, timeout=600) for _ in range(2)]
    for p in runs:
        assert p.returncode == 0, p.stderr
    rows = {}
    for line in runs[1].stdout.splitlines()[1:]:
        parts = line.split()
        if len(parts) == 3 and parts[1].isdigit():
            rows[parts[0]] = parts[2]
    for k in ("model.solver.advance_kernel", "model.qp.gi_solve", "model.loads._kernel", "model.reconstruct._kernel",
              "model.wobble._orders_kernel",
              "adapters._mcap_scan.mcap_message_records", "adapters._cdr.status_bytes"):
        assert rows.get(k) == "cache", (k, runs[1].stdout)  # the second run: everything from the cache
    assert f"{len(rows)} kernels ready" in runs[1].stdout
    assert f"{len(rows)} from the cache, 0 compiled" in runs[1].stdout
    assert NOTICE not in runs[1].stderr
    first = runs[0].stdout
    n_compiled = int(first.split(" compiled\n")[0].rsplit(", ", 1)[1])  # "... from the cache, N compiled"
    assert (NOTICE in runs[0].stderr) == (n_compiled > 0)


_MONITOR_NODE = """
import rclpy
rclpy.init()
from orbiter_ros.nodes.monitor import Monitor
node = Monitor()
node.destroy_node()
rclpy.shutdown()
"""


def test_node_logs_its_compiles(tmp_path: Path) -> None:
    """A real monitor node started on an empty numba cache says in its log what it compiles; on the filled
    cache, nothing."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    logs = []
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", _MONITOR_NODE], capture_output=True, text=True, env=env,
                           timeout=300)
        assert p.returncode == 0, p.stderr
        logs.append(p.stdout + p.stderr)
    assert f"[monitor]: {NOTICE}" in logs[0]
    assert "[monitor]:   compiling adapters._cdr.status_bytes ..." in logs[0]
    assert "[monitor]: compiled " in logs[0]
    assert "compil" not in logs[1]
