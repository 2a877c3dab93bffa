"""The README's Python examples (section "The core from Python") run as written, and say what they claim.

The blocks are taken from README.md itself, so the documentation cannot drift from the code: the first
is checked against independent computations (the modes from numpy's eigenvalues of M⁻¹K, the tilt
magnitude from its definition, the loads from the LoadModel called directly), the second against
``orbiter replay``'s summary of the same bag (the same pipeline object: the same numbers).
"""

from __future__ import annotations

import math
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SECTION = "## The core from Python (a notebook)"


def readme_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index(SECTION)
    end = text.index("\n## ", start + len(SECTION))
    return re.findall(r"```python\n(.*?)```", text[start:end], flags=re.S)


def run_block(code: str) -> dict[str, Any]:
    ns: dict[str, Any] = {"__name__": "__readme__"}
    cwd = os.getcwd()
    os.chdir(ROOT)  # the examples use paths from the repository root
    try:
        exec(compile(code, "README.md", "exec"), ns)
    finally:
        os.chdir(cwd)
    return ns


def test_two_examples() -> None:
    assert len(readme_blocks()) == 2


def test_model_example(capsys: pytest.CaptureFixture[str]) -> None:
    ns = run_block(readme_blocks()[0])
    d, res, n = ns["d"], ns["res"], ns["n"]
    M, K = ns["modes"](d).M, ns["modes"](d).K
    f_numpy = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real)) / (2 * math.pi)
    np.testing.assert_allclose(ns["modes"](d).frequencies_hz, f_numpy, rtol=1e-10)
    assert res.q.shape == (n - 1, 3) and np.isfinite(res.q).all()
    np.testing.assert_allclose(ns["tilt_rad"], np.hypot(res.q[:, 1], res.q[:, 2]), rtol=0, atol=1e-15)
    # the forcing the solver saw is the LoadModel's total, repeated every revolution
    again = ns["LoadModel"](d).from_chamber_pressures(ns["crank"], ns["p"], np.full(ns["crank"].size, 8.0e5))
    np.testing.assert_array_equal(ns["F"][:, 0], again.total.Fz_N)
    # the discrete energy balance closes (a conservation law): kinetic + seal potential - initial = work of the
    # loads - seal dissipation - impact loss + contact work, to round-off of the work done
    from orbiter_ros.model.solver import ENERGY_COLUMNS

    E = dict(zip(ENERGY_COLUMNS, res.energy_J.T, strict=True))
    assert np.abs(E["impact_loss_J"]).max() > 0  # contacts closed and impacts happened
    assert np.abs(E["residual_J"]).max() <= 1e-9 * np.abs(E["work_loads_J"]).max()
    out = capsys.readouterr().out
    assert "design frequencies (Hz):" in out and "last revolution: max tilt" in out


def test_bag_example_gives_the_replay_numbers(tmp_path: Path) -> None:
    from orbiter_ros.model.design import load_design
    from orbiter_ros.replay import ReplayOptions, replay

    ns = run_block(readme_blocks()[1])
    s = replay(ROOT / "bags" / "steady-high-load-a", load_design(),
               ReplayOptions(out_dir=tmp_path / "r", progress=False, rrd=False, results_bag=False))
    assert len(ns["state"]) == s["samples"]
    assert ns["rms_um"] * 1e-6 == pytest.approx(s["model_vs_measured"]["z_o_m"]["rms"], rel=1e-12)
    n_events = sum(len(o.monitor.events) for o in ns["out"]) + len(ns["events"])
    assert n_events == sum(c["events"] for c in s["contacts"].values()) > 0
    # the crank orders: the model's in the summary are these (over the revolutions the probes have too: all)
    np.testing.assert_allclose(np.abs(ns["coef"][:9, 0]), s["orders"]["model"]["z_o_m"]["amplitude"], rtol=1e-12)
    assert ns["n_revs"] == s["orders"]["revolutions"] == 50
