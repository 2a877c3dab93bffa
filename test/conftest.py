"""Shared pytest fixtures."""

from __future__ import annotations

import pytest

from orbiter_ros.model.design import Design, load_design


@pytest.fixture(scope="session")
def reference_design() -> Design:
    """The bundled reference design."""
    return load_design()
