"""colcon builds the ament_python package and the nodes run from the install space."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    colcon = Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.fail("colcon is not installed in the venv (requirements-dev.txt: colcon-common-extensions)")
    ws = tmp_path_factory.mktemp("ws")
    src = ws / "src" / "orbiter_ros"
    ignore = shutil.ignore_patterns(".venv", ".git", "build", "install", "log", "out", "__pycache__", "*.egg-info",
                                    ".mypy_cache", ".ruff_cache", ".pytest_cache", ".hypothesis")
    shutil.copytree(ROOT, src, ignore=ignore)
    p = subprocess.run([str(colcon), "build", "--base-paths", "src"], cwd=ws, capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    return ws / "install"


def _env(install: Path) -> dict[str, str]:
    env = dict(os.environ)
    site = next((install / "orbiter_ros" / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = f"{site}{os.pathsep}{env.get('PYTHONPATH', '')}"
    env["AMENT_PREFIX_PATH"] = f"{install / 'orbiter_ros'}{os.pathsep}{env.get('AMENT_PREFIX_PATH', '')}"
    return env


def test_install_space_layout(install: Path) -> None:
    pkg = install / "orbiter_ros"
    for exe in ("orbiter", "pressure_ingest", "dynamics", "monitor", "bag_replay"):
        assert (pkg / "lib" / "orbiter_ros" / exe).is_file(), exe
    assert (pkg / "share" / "orbiter_ros" / "package.xml").is_file()
    assert (pkg / "share" / "orbiter_ros" / "config" / "reference_compressor.yaml").is_file()
    assert (pkg / "share" / "ament_index" / "resource_index" / "packages" / "orbiter_ros").is_file()
    assert any((pkg / "share" / "orbiter_ros" / "bags").glob("*/metadata.yaml"))


def test_cli_runs_from_install_space(install: Path, tmp_path: Path) -> None:
    exe = install / "orbiter_ros" / "lib" / "orbiter_ros" / "orbiter"
    p = subprocess.run([sys.executable, str(exe), "modes", "--json"], capture_output=True, text=True,
                       env=_env(install), cwd=tmp_path, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert len(out["frequencies_hz"]) == 3
    q = subprocess.run([sys.executable, "-c", "import orbiter_ros.model.design as d; print(d.__file__); "
                        "print(d.config_path('reference_compressor.yaml'))"],
                       capture_output=True, text=True, env=_env(install), cwd=tmp_path, timeout=60)
    mod, cfg = q.stdout.split()
    assert mod.startswith(str(install)), mod  # the installed copy, not the source tree
    assert cfg.startswith(str(install)), cfg  # config found in the install share (ament index)


def test_node_runs_from_install_space(install: Path, tmp_path: Path) -> None:
    """A node from the install space (pressure_ingest: its kernels compile in seconds, the solver's in ~70 s) starts,
    finds its config through ament, says that numba compiles its kernels (the install space's own copy of the code
    has an empty cache), and stops on SIGINT."""
    import signal
    import time

    from rosutil import isolated_domain

    from orbiter_ros.kernels import NOTICE

    env = _env(install)
    env["ROS_DOMAIN_ID"] = str(isolated_domain(1))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["RCUTILS_LOGGING_BUFFERED_STREAM"] = "0"
    exe = install / "orbiter_ros" / "lib" / "orbiter_ros" / "pressure_ingest"
    log = tmp_path / "pressure_ingest.log"
    with log.open("wb") as f:
        proc = subprocess.Popen([sys.executable, str(exe)], stdout=f, stderr=subprocess.STDOUT, env=env, cwd=tmp_path)
        t_end = time.monotonic() + 300
        while time.monotonic() < t_end and proc.poll() is None and "pressure_ingest ready" not in log.read_text():
            time.sleep(0.5)
        alive = proc.poll() is None
        proc.send_signal(signal.SIGINT)
        proc.wait(30)
    out = log.read_text(errors="replace")
    assert alive and "pressure_ingest ready" in out, out
    assert NOTICE in out and "compiling model.loads._kernel" in out, out
    assert proc.returncode == 0, out
