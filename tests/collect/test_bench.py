"""`linetracer-bench collect` runs end to end on a tiny budget (its figures are read, not asserted, here)."""

from bench.cli import main as bench_main


def test_collect_benchmark_prints_rounds_pairs_and_verdicts(tmp_path, capsys):
    assert bench_main(["collect", "--variants", "base", "--episodes", "2", "--steps", "40", "--raw-steps", "40",
                       "--rounds", "2", "--pairs", "2", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| 1 | collect process, workers=2 |" in out and "| 0 | parallel raw, 2 processes |" in out
    assert "- 2 workers / 1, end to end: median" in out and "goal >= 1.8x" in out
    assert "2 paired episodes in one process" in out and "goal >= 0.85" in out
    assert "identical datasets across backends, worker counts and rounds: yes" in out
