"""Fixtures for the viz tests; the read-back helpers live in `tests.viz.rrd`."""

import pytest

from viz import sink


@pytest.fixture
def rrd_dir(tmp_path):
    """A folder for .rrd files; skips when no Rerun CLI is there to verify them."""
    if sink.rerun_cli() is None:
        pytest.skip("the rerun CLI (bundled with rerun-sdk) is not installed, so .rrd files cannot be verified")
    return tmp_path
