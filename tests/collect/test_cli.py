"""The real commands: kill-and-resume, determinism across worker counts, idempotence, one-line errors."""

import json
import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from collect import CollectConfig, open_dataset, run
from collect.cli import main as collect_main
from collect.inspect import main as inspect_main
from tests.collect.conftest import assert_same_arrays, make_fake

# The writer's fault hook (collect/runner.py): the collection dies, as under SIGKILL, after N commits.
FAULT_ENV = "LINETRACER_FAULT_AFTER_COMMITS"
FAULT_EXIT = 137
REAL = dict(variants="base,junction,random", episodes=2, steps=150, seed=11, progress=False)


def _collect_cmd(path: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "collect.cli", "--out", str(path), "--variants", REAL["variants"],
            "--episodes", str(REAL["episodes"]), "--steps", str(REAL["steps"]), "--seed", str(REAL["seed"]),
            "--workers", str(workers), "--no-progress", "--commit-interval-s", "0"]  # a commit per episode


def _error_lines(stderr: str) -> list[str]:
    # pybullet prints its build banner to stderr when imported; that line is not ours.
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted collection, recorded in this process (workers=0)."""
    path = tmp_path_factory.mktemp("ref") / "ref.zarr"
    run(CollectConfig(out=str(path), workers=0, **REAL))
    return path


def _collect_until_fault(path: Path, workers: int, commits: int) -> subprocess.CompletedProcess:
    # stderr to a file, not a pipe: a worker the dead writer left behind would hold a pipe open.
    log = path.with_name(f"{path.name}.{commits}.{workers}.stderr")
    with log.open("w") as err:
        proc = subprocess.Popen(_collect_cmd(path, workers), stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True, env={**os.environ, FAULT_ENV: str(commits)})
        try:
            proc.wait(timeout=120)
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # that worker, so no process outlives the test
            except ProcessLookupError:
                pass
            proc.wait()
    return subprocess.CompletedProcess(proc.args, proc.returncode, None, log.read_text())


def _variant_counts(path: Path) -> dict[str, int]:
    ds = open_dataset(path)
    return dict(Counter(ds.episode_info(e)["variant"] for e in range(ds.num_episodes)))


def test_a_writer_killed_after_a_commit_resumes_to_the_uninterrupted_arrays(reference, tmp_path):
    path = tmp_path / "killed.zarr"
    total = open_dataset(reference).num_episodes
    # With one worker, the first commit holds the first episode and whichever of the (at most 4) in
    # flight behind it are done: at least one episode, and not all six.
    died = _collect_until_fault(path, workers=1, commits=1)
    assert died.returncode == FAULT_EXIT, died.stderr
    first = open_dataset(path).num_episodes  # opens, with only whole episodes
    assert 1 <= first < total
    # Resumed in-process (a commit per episode), killed again after one commit: exactly one more.
    died = _collect_until_fault(path, workers=0, commits=1)
    assert died.returncode == FAULT_EXIT, died.stderr
    assert "already committed" in died.stderr
    assert open_dataset(path).num_episodes == first + 1 < total
    done = subprocess.run(_collect_cmd(path, workers=1), capture_output=True, text=True, timeout=120,
                          env={k: v for k, v in os.environ.items() if k != FAULT_ENV})
    assert done.returncode == 0, done.stderr
    assert f"{first + 1} of {total} episodes already committed" in done.stderr
    # Episodes are conserved across the kills: none lost, none recorded twice.
    assert _variant_counts(path) == _variant_counts(reference) == {"base": 2, "junction": 2, "random": 2}
    assert_same_arrays(path, reference)
    assert open_dataset(path).fingerprint() == open_dataset(reference).fingerprint()


def test_same_seed_gives_identical_arrays_with_one_or_two_workers(reference, tmp_path):
    one, two = tmp_path / "one.zarr", tmp_path / "two.zarr"
    run(CollectConfig(out=str(one), workers=1, **REAL))
    run(CollectConfig(out=str(two), workers=2, **REAL))
    assert_same_arrays(one, reference)
    assert_same_arrays(two, reference)


def test_rerunning_a_complete_collection_does_nothing(reference, capsys):
    before = sorted((p, p.stat().st_mtime_ns) for p in reference.rglob("*"))
    assert collect_main(["--out", str(reference), "--variants", REAL["variants"], "--episodes", "2",
                         "--steps", "150", "--seed", "11", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "recorded now: 0 episodes" in out and "(complete)" in out
    assert sorted((p, p.stat().st_mtime_ns) for p in reference.rglob("*")) == before


def test_summary_and_inspect(reference, capsys):
    assert inspect_main([str(reference)]) == 0
    table = capsys.readouterr().out
    for name in ("base", "junction", "random", "total", "line losses"):
        assert name in table
    assert inspect_main([str(reference), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 6 and summary["complete"]
    assert {name: v["episodes"] for name, v in summary["variants"].items()} == {"base": 2, "junction": 2, "random": 2}
    assert summary["frames"] == sum(v["frames"] for v in summary["variants"].values())


def test_random_episodes_get_their_own_tracks(reference):
    ds = open_dataset(reference)
    info = [ds.episode_info(e) for e in range(ds.num_episodes) if ds.episode_info(e)["variant"] == "random"]
    assert len(info) == 2 and all(i["track"] == "random" and i["track_seed"] >= 0 for i in info)
    assert info[0]["track_seed"] != info[1]["track_seed"]
    first = [ds.episode(i["episode"])["observation.pose"][0] for i in info]
    assert not np.allclose(first[0], first[1])  # different loops start in different places


@pytest.mark.parametrize("args,expected", [
    (["--episodes", "0"], "CollectConfig.episodes must be an integer >= 1, got 0"),
    (["--steps", "-3"], "CollectConfig.steps must be an integer >= 1, got -3"),
    (["--workers", "-1"], "CollectConfig.workers must be an integer >= 0, got -1"),
    (["--variants", "base,loop9"], "unknown variant 'loop9'"),
    (["--variants", "base,base"], "lists a variant twice"),
    (["--append", "--overwrite"], "exclude each other"),
    (["--steps", "many"], "--steps"),
    (["--bogus"], "Unrecognized options: --bogus"),
])
def test_bad_flags_are_one_line_errors(tmp_path, capsys, args, expected):
    with pytest.raises(SystemExit) as exc:
        collect_main(["--out", str(tmp_path / "x"), *args])
    assert exc.value.code == 2
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("linetracer-collect: error: ") and expected in lines[0]
    assert not (tmp_path / "x").exists()


def test_another_config_at_the_path_is_refused_naming_the_difference(fake_dataset, capsys):
    before = sorted((p, p.stat().st_mtime_ns) for p in fake_dataset.rglob("*"))
    code = collect_main(["--out", str(fake_dataset), "--variants", "base,junction,random", "--episodes", "3",
                         "--steps", "40", "--seed", "6", "--no-progress"])
    assert code == 1
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "seed: 5 in the dataset, 6 requested" in lines[0] and "--overwrite" in lines[0]
    assert sorted((p, p.stat().st_mtime_ns) for p in fake_dataset.rglob("*")) == before


def test_inspect_errors_are_one_line_in_a_subprocess(fake_dataset, tmp_path):
    (fake_dataset / "meta" / "seed" / "zarr.json").write_text("{")
    for path, expected in ((tmp_path / "missing", "does not exist"), (fake_dataset, "meta/seed is unreadable")):
        proc = subprocess.run([sys.executable, "-m", "collect.inspect", str(path)], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 1
        lines = _error_lines(proc.stderr)
        assert len(lines) == 1 and lines[0].startswith(f"linetracer-inspect: error: {path}") and expected in lines[0]
        assert "Traceback" not in proc.stderr


def test_collect_on_a_corrupt_store_is_one_line_and_touches_nothing(fake_dataset, capsys):
    (fake_dataset / "zarr.json").write_text("garbage")
    code = collect_main(["--out", str(fake_dataset), "--no-progress"])
    assert code == 1
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "corrupt store, unreadable root metadata" in lines[0]
    assert (fake_dataset / "zarr.json").read_text() == "garbage"


def test_append_grows_a_collection_to_what_a_fresh_run_gives(tmp_path):
    grown, fresh = tmp_path / "grown.zarr", tmp_path / "fresh.zarr"
    make_fake(grown, episodes=2)
    make_fake(grown, episodes=4, append=True)
    make_fake(fresh, episodes=4)
    assert_same_arrays(grown, fresh)
