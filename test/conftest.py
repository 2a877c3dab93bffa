"""Shared pytest fixtures; the session's own table cache (``ORBITER_CACHE_DIR``, inherited by subprocesses)."""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

from orbiter_ros.model.cache import CACHE_ENV
from orbiter_ros.model.design import Design, load_design
from orbiter_ros.report import PLOT_WORKER_ENV

_OWN_CACHE: str | None = None


def pytest_configure(config: pytest.Config) -> None:
    """Tests (and the processes they start) share a fresh cache of design tables, not the user's ~/.cache."""
    global _OWN_CACHE
    if "ROS_DOMAIN_ID" not in os.environ:  # nodes a test starts without a domain of its own: not on the user's 0
        from rosutil import isolated_domain

        os.environ["ROS_DOMAIN_ID"] = str(isolated_domain(90))
    # the suite runs on every core (pytest-xdist): a plot worker per command would only add its start and imports
    # (~1 s of CPU each, ~100 commands); test_report's tests of the worker and test_replay's main run set it back
    os.environ.setdefault(PLOT_WORKER_ENV, "0")
    if CACHE_ENV not in os.environ:
        _OWN_CACHE = tempfile.mkdtemp(prefix="orbiter-test-cache-")
        os.environ[CACHE_ENV] = _OWN_CACHE


def pytest_unconfigure(config: pytest.Config) -> None:
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
        os.environ.pop(CACHE_ENV, None)


@pytest.fixture(scope="session")
def reference_design() -> Design:
    """The bundled reference design."""
    return load_design()
