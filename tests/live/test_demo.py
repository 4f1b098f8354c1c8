import json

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
    for path in summary["rerun_files"]:
        ok, message = verify_rrd(path)
        assert ok, (path, message)
    report = json.loads((out / "eval.json").read_text())
    assert {"mtafa", "mtafa[residual]", "prednet", "lstm", "lstm_action", "copy_last"} == set(report["models"])


def test_demo_refuses_too_few_episodes(capsys):
    assert main(["--episodes", "1"]) == 2
    assert "--episodes" in capsys.readouterr().err
