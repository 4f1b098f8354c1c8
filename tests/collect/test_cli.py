"""The real commands: kill-and-resume, determinism across worker counts, idempotence, one-line errors."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import psutil
import pytest

from collect import CollectConfig, open_dataset, run
from collect.cli import main as collect_main
from collect.inspect import main as inspect_main
from tests.collect.conftest import assert_same_arrays, make_fake

# The writer's fault hooks (collect/runner.py): after N commits the collection dies, as under SIGKILL,
# or is interrupted, as by Ctrl-C.
FAULT_ENV = "LINETRACER_FAULT_AFTER_COMMITS"
FAULT_EXIT = 137
INTERRUPT_ENV = "LINETRACER_INTERRUPT_AFTER_COMMITS"
INTERRUPT_EXIT = 130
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


def _collect_until_fault(path: Path, workers: int, commits: int, hook: str = FAULT_ENV,
                         at_exit: list | None = None) -> subprocess.CompletedProcess:
    """The command with `hook` set to `commits`, in a session of its own; `at_exit` gets the processes
    left in that session the moment the command has exited."""
    # stderr to a file, not a pipe: a worker the dead writer left behind would hold a pipe open.
    log = path.with_name(f"{path.name}.{commits}.{workers}.stderr")
    with log.open("w") as err:
        proc = subprocess.Popen(_collect_cmd(path, workers), stdout=subprocess.DEVNULL, stderr=err,
                                start_new_session=True, env={**os.environ, hook: str(commits)})
        try:
            proc.wait(timeout=120)
            if at_exit is not None:
                at_exit.extend(_in_session(proc.pid))
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # that worker, so no process outlives the test
            except ProcessLookupError:
                pass
            proc.wait()
    return subprocess.CompletedProcess(proc.args, proc.returncode, None, log.read_text())


def _in_session(sid: int) -> list[tuple[psutil.Process, str]]:
    """The live processes of session `sid` with their command lines (a zombie has exited: not counted,
    as an init that does not reap may keep it listed)."""
    found = []
    for proc in psutil.process_iter():
        try:
            if os.getsid(proc.pid) == sid and proc.status() != psutil.STATUS_ZOMBIE:
                found.append((proc, " ".join(proc.cmdline())))
        except (psutil.Error, ProcessLookupError, PermissionError):
            pass
    return found


def _gone_within(procs: list[psutil.Process], timeout_s: float) -> list[psutil.Process]:
    """Those of `procs` still running (zombies aside) after waiting up to `timeout_s` for them."""
    def running(proc: psutil.Process) -> bool:
        try:
            return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
        except psutil.NoSuchProcess:
            return False

    deadline = time.monotonic() + timeout_s
    while True:
        alive = [p for p in procs if running(p)]
        if not alive or time.monotonic() > deadline:
            return alive
        psutil.wait_procs(alive, timeout=0.1)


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


def test_ctrl_c_exits_130_says_what_is_committed_ends_the_workers_and_the_same_command_resumes(reference, tmp_path):
    path = tmp_path / "interrupted.zarr"
    total = open_dataset(reference).num_episodes
    left = []
    # Two workers, at most 4 episodes in flight: the first commit holds at least one and not all six.
    stopped = _collect_until_fault(path, workers=2, commits=1, hook=INTERRUPT_ENV, at_exit=left)
    assert stopped.returncode == INTERRUPT_EXIT, stopped.stderr
    committed = open_dataset(path).num_episodes
    assert 1 <= committed < total
    lines = _error_lines(stopped.stderr)
    assert len(lines) == 1, stopped.stderr  # one line, no traceback from the writer or its workers
    assert f"interrupted: {committed} of {total} episodes committed to {path}" in lines[0]
    assert lines[0].endswith("run the same command to resume: linetracer-collect " + " ".join(_collect_cmd(path, 2)[3:]))
    # The workers were ended before the command exited; only multiprocessing's resource tracker, which
    # exits once it reads the end of its pipe from the gone parent, may still be on its way out, and a
    # process already tearing down (Linux empties its cmdline before it turns zombie). Both must be gone
    # within the timeout below.
    assert [cmd for _, cmd in left if cmd and "resource_tracker" not in cmd] == []
    assert _gone_within([p for p, _ in left], timeout_s=30) == []
    done = subprocess.run(_collect_cmd(path, workers=2), capture_output=True, text=True, timeout=120,
                          env={k: v for k, v in os.environ.items() if k != INTERRUPT_ENV})
    assert done.returncode == 0, done.stderr
    assert f"{committed} of {total} episodes already committed" in done.stderr
    assert _variant_counts(path) == _variant_counts(reference) == {"base": 2, "junction": 2, "random": 2}
    assert_same_arrays(path, reference)


def test_ctrl_c_during_a_commit_is_raised_after_it():
    from commandline import interrupts_held

    steps = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_held():
            os.kill(os.getpid(), signal.SIGINT)  # handled before kill returns: the signal is for this process
            steps.append("rest of the commit")
    assert steps == ["rest of the commit"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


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
    (["--bogus"], "unrecognized arguments: --bogus"),
])
def test_bad_flags_are_one_line_errors(tmp_path, capsys, args, expected):
    assert collect_main(["--out", str(tmp_path / "x"), *args]) == 2
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("linetracer-collect: error: ") and expected in lines[0]
    assert not (tmp_path / "x").exists()


def test_another_config_at_the_path_is_refused_naming_the_difference(fake_dataset, capsys):
    before = sorted((p, p.stat().st_mtime_ns) for p in fake_dataset.rglob("*"))
    code = collect_main(["--out", str(fake_dataset), "--variants", "base,junction,random", "--episodes", "3",
                         "--steps", "40", "--seed", "6", "--no-progress"])
    assert code == 2
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "seed: 5 in the dataset, 6 requested" in lines[0] and "--overwrite" in lines[0]
    assert sorted((p, p.stat().st_mtime_ns) for p in fake_dataset.rglob("*")) == before


def test_inspect_errors_are_one_line_in_a_subprocess(fake_dataset, tmp_path):
    (fake_dataset / "meta" / "seed" / "zarr.json").write_text("{")
    for path, expected in ((tmp_path / "missing", "does not exist"), (fake_dataset, "meta/seed is unreadable")):
        proc = subprocess.run([sys.executable, "-m", "collect.inspect", str(path)], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 2
        lines = _error_lines(proc.stderr)
        assert len(lines) == 1 and lines[0].startswith(f"linetracer-inspect: error: {path}") and expected in lines[0]
        assert "Traceback" not in proc.stderr


def test_collect_on_a_corrupt_store_is_one_line_and_touches_nothing(fake_dataset, capsys):
    (fake_dataset / "zarr.json").write_text("garbage")
    code = collect_main(["--out", str(fake_dataset), "--no-progress"])
    assert code == 2
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "corrupt store, unreadable root metadata" in lines[0]
    assert (fake_dataset / "zarr.json").read_text() == "garbage"


def test_append_grows_a_collection_to_what_a_fresh_run_gives(tmp_path):
    grown, fresh = tmp_path / "grown.zarr", tmp_path / "fresh.zarr"
    make_fake(grown, episodes=2)
    make_fake(grown, episodes=4, append=True)
    make_fake(fresh, episodes=4)
    assert_same_arrays(grown, fresh)


def _committed(path: Path) -> int:
    """Episodes committed to the store at `path` so far (0 before it exists), from its root metadata."""
    try:
        return json.loads((path / "zarr.json").read_text())["attributes"]["commit"]["num_episodes"]
    except (OSError, ValueError, KeyError):
        return 0


@pytest.mark.parametrize("workers", [0, 1, 2])
def test_ctrl_c_to_the_process_group_is_one_line_whatever_the_workers(tmp_path, workers):
    """SIGINT to the whole process group, as a terminal sends it, while episodes are in flight: exit 130 and
    the one line, never a traceback (the pool's thread once failed on futures cancelled from outside it; in
    the command's own process, an env's physics client once stayed half made)."""
    path = tmp_path / "sigint.zarr"
    cmd = [sys.executable, "-m", "collect.cli", "--out", str(path), "--variants", "base,junction,random",
           "--episodes", "4", "--steps", "400", "--workers", str(workers), "--no-progress", "--commit-interval-s", "0"]
    with (tmp_path / "stderr").open("w") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)
        try:
            deadline = time.monotonic() + 120
            while _committed(path) < 1 and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            os.killpg(proc.pid, signal.SIGINT)
            code = proc.wait(timeout=60)
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
    stderr = (tmp_path / "stderr").read_text()
    lines = _error_lines(stderr)
    assert code == INTERRUPT_EXIT and len(lines) == 1 and "Traceback" not in stderr, stderr
    assert lines[0].startswith("linetracer-collect: interrupted: ")
    assert 1 <= open_dataset(path).num_episodes < 12


def test_an_out_that_cannot_be_created_is_a_usage_error_in_one_sentence(tmp_path, capsys):
    blocker = tmp_path / "file.txt"
    blocker.write_text("not a folder")
    assert collect_main(["--out", str(blocker / "lt.zarr"), "--episodes", "1", "--steps", "5", "--workers", "0",
                         "--no-progress"]) == 2
    lines = _error_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith(f"linetracer-collect: error: {blocker / 'lt.zarr'}: cannot create"), lines
    assert blocker.read_text() == "not a folder"


def test_inspect_verify_reads_every_chunk_and_names_the_corrupt_episodes(reference, tmp_path, capsys):
    import shutil

    import zarr

    assert inspect_main([str(reference), "--verify"]) == 0
    assert "verified: " in capsys.readouterr().out
    ds = open_dataset(reference)
    wrong_value = tmp_path / "nan.zarr"
    shutil.copytree(reference, wrong_value)
    frame = int(ds.episode_starts[3]) + 7
    zarr.open_array(str(wrong_value / "data" / "observation.pose"), mode="r+")[frame] = [np.nan, 0.0, 0.0]
    zarr.open_array(str(wrong_value / "data" / "observation.image"), mode="r+")[frame + 300, 0, 0] = 7
    unreadable = tmp_path / "garbage.zarr"
    shutil.copytree(reference, unreadable)
    (unreadable / "data" / "action" / "c" / "0" / "0").write_bytes(b"\x00 not a zstd frame " * 8)
    # Without --verify, the value rules are not checked: the summary prints.
    assert inspect_main([str(wrong_value)]) == 0
    capsys.readouterr()
    assert inspect_main([str(wrong_value), "--verify"]) == 2
    (line,) = _error_lines(capsys.readouterr().err)
    late = int(ds.data["episode_index"][frame + 300])
    assert line.startswith(f"linetracer-inspect: error: {wrong_value}: 2 corrupt episode(s): 3, {late} (")
    assert "data/observation.pose" in line and "data/observation.image" in line
    assert inspect_main([str(unreadable), "--verify"]) == 2
    (line,) = _error_lines(capsys.readouterr().err)
    everyone = ", ".join(map(str, range(ds.num_episodes)))  # chunk 0 holds every frame of this small store
    assert f"{ds.num_episodes} corrupt episode(s): {everyone}" in line and "data/action chunk 0 unreadable" in line
