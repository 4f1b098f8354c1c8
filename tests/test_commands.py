"""Every `linetracer-*` command keeps one convention (commandline/command.py, README "Exit codes"): a usage error
(a bad flag, a missing input, an impossible value) is exit status 2 and one stderr line `PROG: error: ...`;
a failure at run time is 1, Ctrl-C 130; the shared flags (`--explore`, `--rerun`) parse alike."""

from __future__ import annotations

import importlib
import tomllib
from pathlib import Path

import pytest

from commandline import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, command_line, parse, run_command

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def _usage_errors(tmp: Path) -> dict[str, list[list[str]]]:
    """Per command: argument lists that must each be a usage error (the first a bad flag)."""
    missing = str(tmp / "missing")
    return {
        "linetracer-sim": [["--no-such-flag"], ["--track", f"{missing}.json"], ["--steps", "0"]],
        "linetracer-track": [["--no-such-flag"], ["--track", f"{missing}.json", "--check"]],
        "linetracer-bench": [["no-such-benchmark"]],
        "linetracer-collect": [["--no-such-flag"], ["--out", str(tmp / "c.zarr"), "--variants", f"{missing}.json"]],
        "linetracer-inspect": [["--no-such-flag"], [f"{missing}.zarr"]],
        "linetracer-viz": [["--no-such-flag"], [f"{missing}.zarr"]],
        "linetracer-run": [["--no-such-flag"], ["--out", str(tmp / "r"), "--checkpoint", missing, "--no-progress"],
                           ["--out", str(tmp / "r"), "--rerun", "nowhere"]],
        "linetracer-train": [["--no-such-flag"], ["--data", f"{missing}.zarr", "--out", str(tmp / "t")]],
        "linetracer-eval": [["--no-such-flag"],
                            ["--checkpoint", missing, "--data", f"{missing}.zarr", "--out", str(tmp / "e.json")]],
        "linetracer-demo": [["--no-such-flag"], ["--out", str(tmp / "d"), "--episodes", "1"]],
        "linetracer-report": [["--no-such-flag"], ["--out", str(tmp / "p"), "--mode", "huge"]],
    }


def _main(command: str):
    module, _, name = SCRIPTS[command].partition(":")
    return getattr(importlib.import_module(module), name)


def test_every_command_is_covered(tmp_path):
    assert set(_usage_errors(tmp_path)) == set(SCRIPTS)


@pytest.mark.parametrize("command", sorted(SCRIPTS))
def test_a_usage_error_is_exit_2_and_one_line_naming_the_command(command, tmp_path, capsys):
    for argv in _usage_errors(tmp_path)[command]:
        assert _main(command)(argv) == EXIT_USAGE, argv
        lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"{command}: error: "), (argv, lines)
        assert "Traceback" not in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written


def test_run_time_failures_and_ctrl_c(capsys):
    from envs.drive import SimCommand

    def diverge(cfg):
        raise RuntimeError("loss is nan at step 3\n(lower --lr)")

    def interrupt(cfg):
        raise KeyboardInterrupt

    assert run_command("linetracer-x", SimCommand, [], diverge) == EXIT_FAILURE
    assert capsys.readouterr().err == "linetracer-x: error: loss is nan at step 3 (lower --lr)\n"
    assert run_command("linetracer-x", SimCommand, [], interrupt) == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "linetracer-x: interrupted\n"
    assert run_command("linetracer-x", SimCommand, ["--help"], diverge) == 0
    assert "usage" in capsys.readouterr().out


def test_explore_is_one_flag():
    from collect.config import CollectConfig
    from live.config import LiveConfig
    from envs.drive import SimCommand

    assert parse(SimCommand, ["--no-explore"], "sim").explore is False
    with pytest.raises(SystemExit):  # the old spelling is gone
        parse(SimCommand, ["--no-exploration"], "sim")
    assert parse(LiveConfig, ["--explore"], "run").explore is True
    assert "explore" in {f for f in CollectConfig.__dataclass_fields__}


@pytest.mark.parametrize("argv, sink", [
    ([], "file"), (["--rerun", "none"], "none"), (["--rerun", "file", "x.rrd"], "file x.rrd"),
    (["--rerun", "file x.rrd"], "file x.rrd"), (["--rerun", "connect", "127.0.0.1:9876"], "connect 127.0.0.1:9876"),
    (["--rerun", "connect 127.0.0.1:9876"], "connect 127.0.0.1:9876"), (["--rerun", "spawn"], "spawn"),
])
def test_rerun_is_one_type_in_train_run_and_viz(argv, sink):
    from collect.view import ViewConfig
    from live.config import LiveConfig
    from train.config import TrainConfig
    from viz.sink import parse_sink

    assert parse(TrainConfig, ["--data", "d.zarr", "--out", "o", *argv], "train").rerun == sink
    assert parse(LiveConfig, argv, "run").rerun == sink
    assert parse(ViewConfig, ["d.zarr", *argv], "viz").rerun == sink
    assert parse_sink(sink).kind == sink.split()[0]


def test_a_bad_rerun_sink_is_refused_while_parsing(capsys):
    from train.config import TrainConfig

    with pytest.raises(SystemExit) as stop:
        parse(TrainConfig, ["--data", "d.zarr", "--out", "o", "--rerun", "spawn", "now"], "linetracer-train")
    assert stop.value.code == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("linetracer-train: error: ") and "--rerun spawn takes no argument" in err


@pytest.mark.parametrize("message, argv", [
    ("unrecognized arguments: --stepz 3 (--help lists the flags)", ["--stepz", "3"]),
    ("--steps: invalid literal for int() with base 10: 'many'", ["--steps", "many"]),
    ("--steps must be >= 1, got 0", ["--steps", "0"]),  # SimCommand.__post_init__, reported by tyro's event
    ("--track needs a value", ["--track"]),
])
def test_a_rejected_argument_list_is_the_sentence_tyro_reports_it_with(message, argv, capsys):
    from envs.drive import SimCommand

    with pytest.raises(SystemExit) as stop:
        parse(SimCommand, argv, "linetracer-sim")
    assert stop.value.code == EXIT_USAGE
    assert capsys.readouterr().err == f"linetracer-sim: error: {message}\n"


def test_a_missing_required_flag_is_named(capsys):
    from train.config import TrainConfig

    with pytest.raises(SystemExit):
        parse(TrainConfig, ["--out", "o"], "linetracer-train")
    assert capsys.readouterr().err == "linetracer-train: error: missing --data (--help lists the flags)\n"


def _configs(tmp: Path) -> list:
    """One config of each kind whose command line is printed for a user to run, with fields off their defaults
    of every kind: bools both ways, tuples, paths, a nested config, a RerunFlag, a positional."""
    from collect.config import CollectConfig
    from collect.view import ViewConfig
    from live.config import LiveConfig
    from robot import FamilyConfig
    from robot.cue import CueDelayConfig
    from train.config import TrainConfig
    from train.evaluate import EvalConfig

    return [
        CollectConfig(out=str(tmp / "d.zarr"), variants="base,procedural", episodes=3, workers=0, explore=False,
                      family=FamilyConfig(width_m=(0.02, 0.03))),
        CollectConfig(out=str(tmp / "c.zarr"), variants="cue_delay", cue=CueDelayConfig(delays_steps=(10, 25))),
        TrainConfig(data=str(tmp / "d.zarr"), out=tmp / "run", steps=7, model="lstm", val_variants=("base",),
                    split="variant", rerun="file x.rrd", progress=False),
        EvalConfig(checkpoint=tmp / "run", data=str(tmp / "d.zarr"), out=tmp / "e.json",
                   baselines=(tmp / "a", tmp / "b"), horizon=10),
        LiveConfig(out=tmp / "live", checkpoint=tmp / "run", track="junction", baselines=(tmp / "a",),
                   rerun="none", explore=True),
        ViewConfig(path=str(tmp / "d.zarr"), episode=2, rerun="spawn"),
    ]


def test_a_printed_command_parses_back_into_its_config(tmp_path):
    import shlex

    for cfg in _configs(tmp_path):
        line = command_line("linetracer-x", cfg)
        words = shlex.split(line)
        assert words[0] == "linetracer-x"
        assert parse(type(cfg), words[1:], "linetracer-x") == cfg, line


def test_a_printed_command_names_only_what_differs_from_the_defaults(tmp_path):
    from live.config import LiveConfig

    assert command_line("linetracer-run", LiveConfig()) == "linetracer-run"
    assert (command_line("linetracer-run", LiveConfig(steps=5, progress=False), skip=("progress",))
            == "linetracer-run --steps 5")
    assert command_line("linetracer-run", LiveConfig(out=tmp_path / "a b", explore=True)) == (
        f"linetracer-run --out '{tmp_path}/a b' --explore")
