"""`linetracer-run --gui` on a virtual X display: the predicted pixels show in PyBullet's window.

Xvfb is started here on a display number it picks itself (-displayfd), so the test needs no display of
its own and never takes one in use; the run and the screenshots happen in a subprocess (tests/live/gui_shot.py).
"""

import os
import select
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.live.gui_shot import overlay_pixels

ROOT = Path(__file__).resolve().parents[2]
STEPS = 24
START_TIMEOUT_S = 15


@pytest.fixture
def virtual_display():
    """DISPLAY of a fresh Xvfb (24-bit, as the screenshots read it), stopped afterwards."""
    if shutil.which("Xvfb") is None:
        pytest.skip("no Xvfb on PATH (apt-get install xvfb): the --gui overlay needs an X display to draw into")
    read_fd, write_fd = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "800x600x24", "-nolisten", "tcp"],
                              pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    os.close(write_fd)
    try:
        number = b""
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([read_fd], [], [], START_TIMEOUT_S)
            chunk = os.read(read_fd, 16) if ready else b""
            if not chunk:  # Xvfb exited, or said nothing in time
                server.kill()
                pytest.fail(f"Xvfb did not start: {server.communicate()[1].decode(errors='replace').strip()}")
            number += chunk
        yield f":{number.decode().strip()}"
    finally:
        os.close(read_fd)
        if server.poll() is None:
            server.terminate()
            try:
                server.wait(timeout=10)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait()


def test_gui_run_draws_the_predicted_pixels_in_the_window(virtual_display, tmp_path):
    shots = tmp_path / "shots.npz"
    run = subprocess.run(
        [sys.executable, "-m", "tests.live.gui_shot", str(shots), "--gui", "--steps", str(STEPS),
         "--out", str(tmp_path / "run"), "--rerun", "none", "--no-progress", "--threads", "1"],
        cwd=ROOT, env={**os.environ, "DISPLAY": virtual_display}, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    assert f"{STEPS} steps" in run.stdout
    with np.load(shots) as saved:
        drawn, removed = saved["with_overlay"], saved["without_overlay"]
    assert drawn.ndim == 3 and drawn.shape[-1] == 3 and drawn.std() > 0  # a rendered scene, not a blank screen
    # The shipped model sees the line ahead: its likely pixels are magenta points on the floor...
    assert overlay_pixels(drawn).sum() >= 20
    # ... and the colour is the overlay's: shown an all-zero prediction, it leaves none of it on screen.
    assert overlay_pixels(removed).sum() == 0
