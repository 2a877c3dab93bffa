"""A headless Rerun viewer (Vulkan software renderer, Mesa lavapipe) shows the recording of
``orbiter replay`` on a bundled bag laid out by the blueprint: every view of the blueprint is
present and healthy, and the screenshot is not a blank page (compared with the same viewer's
screenshot before anything is loaded).

Needs Debian's ``mesa-vulkan-drivers`` (``bash tools/sysdeps.sh``, run by ``make pytest``). The
test skips only when those packages are missing and cannot be installed (not root); as root (CI)
it installs them and must pass.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from imgutil import colours

ROOT = Path(__file__).resolve().parent.parent


def _vulkan_ready() -> str | None:
    """None when the software Vulkan driver is installed (installing it if root), else the reason."""
    r = subprocess.run(["bash", str(ROOT / "tools" / "sysdeps.sh")], capture_output=True, text=True, timeout=600)
    icd = list(Path("/usr/share/vulkan/icd.d").glob("lvp_icd*.json"))
    if icd:
        return None
    if os.geteuid() == 0:
        pytest.fail(f"tools/sysdeps.sh ran as root but installed no lavapipe ICD: {r.stderr.strip()}")
    return f"no Vulkan software renderer and not root to install it ({r.stderr.strip()})"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _rerun_exe() -> str:
    exe = Path(sys.executable).parent / "rerun"
    found = str(exe) if exe.exists() else shutil.which("rerun")
    assert found, "the rerun viewer executable (rerun-sdk's 'rerun') is not installed"
    return found


def _image(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    img = np.asarray(mpimg.imread(str(path)))
    return (img[..., :3] * 255).astype(np.uint8) if img.dtype != np.uint8 else img[..., :3]


def _wait(fn: Any, what: str, timeout_s: float = 20.0) -> Any:
    t0 = time.monotonic()
    while True:
        try:
            v = fn()
            if v:
                return v
        except Exception:  # the viewer is still starting
            pass
        if time.monotonic() - t0 > timeout_s:
            pytest.fail(f"viewer: timed out waiting for {what}")
        time.sleep(0.2)


def test_headless_screenshot_shows_layout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reason = _vulkan_ready()
    if reason:
        pytest.skip(reason)
    from rerun.experimental import ViewerClient
    from test_rerun import read_rrd, times

    from orbiter_ros.adapters.blueprint import VIEW_NAMES, scene_view_name

    out = tmp_path / "replay"
    r = subprocess.run([sys.executable, "-m", "orbiter_ros", "replay", str(ROOT / "bags" / "steady-high-load-a"),
                        "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    rrd = out / "recording.rrd"
    last_crank_deg = int(times(read_rrd(rrd)["/model/wobble/z_o_um"], "crank").max())
    if not os.environ.get("XDG_RUNTIME_DIR"):
        monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))  # the viewer warns without one
    viewer = ViewerClient.spawn(headless=True, port=_free_port(), hide_welcome_screen=True,
                                executable_path=_rerun_exe())
    try:
        _wait(lambda: viewer.get_state().viewer_version, "the viewer to answer")
        blank = tmp_path / "blank.png"
        viewer.save_screenshot(str(blank))
        viewer.open(str(rrd))
        state = _wait(lambda: (s := viewer.get_state()) and not s.loading and s.views and s, "the recording")
        viewer.set_time("crank", sequence=last_crank_deg, play_state="paused")
        time.sleep(1.0)
        state = viewer.get_state()
        names = {v.name: v for v in state.views}
        for n in (*VIEW_NAMES, scene_view_name(500.0)):
            assert n in names, f"view {n!r} missing; the viewer shows {sorted(names)}"
            assert names[n].visible, f"view {n!r} is not visible"
            errors = [r.summary for r in names[n].reports if r.severity == "error"]
            assert not errors, f"view {n!r} reports {errors}"
        shot = tmp_path / "screenshot.png"
        viewer.save_screenshot(str(shot))
        # each data view, shot alone, has content (not one flat colour)
        for n in ("Model tilt trajectory θx–θy (mrad)", "Model z_o (µm)", "Contact force per family (N)",
                  "Pressures (bar abs)", "z_o by crank order (µm): model | measured",
                  "Largest tilt by crank order (mrad)", scene_view_name(500.0)):
            p = tmp_path / f"view_{abs(hash(n))}.png"
            viewer.save_screenshot(str(p), view_id=names[n].view_id)
            v = _image(p).reshape(-1, 3)
            n_colours = colours(v)
            assert n_colours > 20, f"view {n!r} looks empty ({n_colours} colours)"
        # the crank-order bar charts: bars of both colours, model and measured (an empty chart has axes and text)
        from orbiter_ros.adapters.rerun_log import MEASURED_COLOR, MODEL_COLOR

        for n in VIEW_NAMES[-2:]:
            p = tmp_path / f"bars_{abs(hash(n))}.png"
            viewer.save_screenshot(str(p), view_id=names[n].view_id)
            v = _image(p).reshape(-1, 3).astype(int)
            for rgb in (MODEL_COLOR, MEASURED_COLOR):
                share = float((np.abs(v - np.asarray(rgb)).max(axis=1) <= 40).mean())
                assert share > 0.01, f"view {n!r}: {share:.2%} of its pixels in the bars' colour {rgb}"
    finally:
        viewer.quit()
    keep = os.environ.get("ORBITER_SCREENSHOT_DIR")
    if keep:
        shutil.copy(shot, Path(keep) / "screenshot.png")
    img, ref = _image(shot), _image(blank)
    assert img.shape == ref.shape and img.shape[0] >= 600
    # plots are thin lines on a dark background: a few percent of the pixels, spread over the screen
    changed = np.any(np.abs(img.astype(int) - ref.astype(int)) > 24, axis=-1)
    assert changed.mean() > 0.03, f"only {changed.mean():.1%} of the pixels differ from the blank viewer"

    def busy_tiles(a: np.ndarray) -> int:
        """Tiles of a 4 x 4 grid with detail of their own (not one flat colour)."""
        h, w = a.shape[0] // 4, a.shape[1] // 4
        return sum(float(a[i * h:(i + 1) * h, j * w:(j + 1) * w].std()) > 8.0 for i in range(4) for j in range(4))

    busy, busy_blank = busy_tiles(img), busy_tiles(ref)
    assert busy >= 14 and busy >= busy_blank + 8, f"{busy} of 16 screen tiles have content (blank: {busy_blank})"
    n_colours = colours(img)
    n_blank = colours(ref)
    assert n_colours > 5 * n_blank, f"{n_colours} colours vs {n_blank} on the blank viewer"
