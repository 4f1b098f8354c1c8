import dataclasses
import json
import shlex

from collect import open_dataset
from collect.config import CollectConfig
from commandline import parse
from live.config import LiveConfig
from train.checkpoint import load_checkpoint
from train.config import TrainConfig
from train.evaluate import EvalConfig

from live.demo import main
from viz.sink import verify_rrd


def test_demo_runs_the_whole_pipeline_on_a_tiny_budget(tmp_path, capsys):
    out = tmp_path / "demo"
    args = ["--out", str(out), "--episodes", "2", "--steps", "40", "--train-steps", "2", "--live-steps", "20",
            "--no-progress", "--workers", "1"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "| mtafa |" in printed and "| copy_last |" in printed and "rerun " in printed
    summary = json.loads((out / "demo.json").read_text())
    assert len(summary["commands"]) == 1 + 5 + 1 + 1
    # Each printed command is the config the demo ran: it parses back into it (progress bars aside).
    collect_cmd, *train_cmds, eval_cmd, live_cmd = [shlex.split(c) for c in summary["commands"]]
    assert collect_cmd[0] == "linetracer-collect"
    collected = parse(CollectConfig, collect_cmd[1:], "collect")
    assert collected.dataset_config() == open_dataset(out / "data.zarr").runs[0]["config"]
    for words in train_cmds:
        trained = parse(TrainConfig, words[1:], "train")
        ckpt = load_checkpoint(trained.out / "checkpoint.pt")
        ran = TrainConfig.from_dict(ckpt["train_config"])  # the threads train_all chose, side by side
        assert trained.differences(dataclasses.replace(ran, threads=0)) == [] and trained.steps == 2
    assert parse(EvalConfig, eval_cmd[1:], "eval").out == out / "eval.json"
    ran = json.loads((out / "live" / "metrics.json").read_text())["config"]
    assert parse(LiveConfig, live_cmd[1:], "run").to_dict() == {**ran, "progress": True}
    for path in summary["rerun_files"]:
        ok, message = verify_rrd(path)
        assert ok, (path, message)
    report = json.loads((out / "eval.json").read_text())
    assert {"mtafa", "mtafa[residual]", "prednet", "lstm", "lstm_action", "copy_last"} == set(report["models"])


def test_demo_refuses_too_few_episodes(capsys):
    assert main(["--episodes", "1"]) == 2
    assert "--episodes" in capsys.readouterr().err
