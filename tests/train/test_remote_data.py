"""linetracer-train and linetracer-eval read a dataset at an fsspec URL (the in-memory filesystem here)."""

import fsspec

from tests.collect.conftest import make_fake
from train.cli import main as train_main
from train.evaluate import main as eval_main


def test_train_and_evaluate_from_a_url(tmp_path):
    url = "memory://linetracer-test/remote.zarr"
    fsspec.filesystem("memory").store.clear()
    try:
        make_fake(url)
        run_dir = tmp_path / "run"
        assert train_main(["--data", url, "--out", str(run_dir), "--steps", "2", "--window", "6", "--batch", "2",
                           "--rerun", "none", "--no-progress", "--threads", "1"]) == 0
        assert eval_main(["--checkpoint", str(run_dir), "--data", url, "--out", str(tmp_path / "eval.json"),
                          "--horizon", "2"]) == 0
        assert url in (tmp_path / "eval.md").read_text()
    finally:
        fsspec.filesystem("memory").store.clear()
