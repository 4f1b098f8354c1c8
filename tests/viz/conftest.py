"""Fixtures for the viz tests; the read-back helpers live in `tests.viz.rrd`, the browser's in
`tests.viz.browser`.

The viewer test's browser work (recordings, Chromium, the viewer drawing every tab: ~1.5 minutes, most of it
software rendering) starts in a process of its own as soon as the session has collected that test, and runs
beside the rest of the suite, which mostly keeps one of the two cores busy; the test waits for it and judges
what it saw (tests/viz/test_viewer.py).
"""

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from viz import sink

VIEWER_TEST = "tests/viz/test_viewer.py"
ROOT = Path(__file__).resolve().parent.parent.parent


def pytest_collection_finish(session):
    from tests.viz import browser

    if browser.why_not() is not None or not any(item.nodeid.startswith(VIEWER_TEST) for item in session.items):
        return
    folder = Path(tempfile.mkdtemp(prefix="linetracer-viewer-"))
    log = (folder / "browser.log").open("w")
    session.config._viewer_check = (folder, subprocess.Popen(
        [sys.executable, "-m", "tests.viz.browser", "--check", str(folder)], cwd=ROOT, stdout=log,
        stderr=subprocess.STDOUT, start_new_session=True))


def pytest_sessionfinish(session):
    started = getattr(session.config, "_viewer_check", None)
    if started is not None and started[1].poll() is None:
        started[1].kill()
        started[1].wait()


@pytest.fixture
def viewer_check(request) -> Path:
    """The folder of the background browser check, once it has finished (its found.json, screenshots, log)."""
    started = getattr(request.config, "_viewer_check", None)
    if started is None:
        pytest.skip("the browser check was not started (the viewer test was not collected)")
    folder, proc = started
    code = proc.wait(timeout=600)
    assert code == 0, f"the browser check failed (exit status {code}):\n" + (folder / "browser.log").read_text()[-3000:]
    return folder


@pytest.fixture
def rrd_dir(tmp_path):
    """A folder for .rrd files; skips when no Rerun CLI is there to verify them."""
    if sink.rerun_cli() is None:
        pytest.skip("the rerun CLI (bundled with rerun-sdk) is not installed, so .rrd files cannot be verified")
    return tmp_path
