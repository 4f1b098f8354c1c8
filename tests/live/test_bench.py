"""`linetracer-bench live` runs end to end on a tiny budget (its figures are checked by reading them, not here)."""

from bench.cli import main as bench_main


def test_live_benchmark_perf_tables(tiny_checkpoint, capsys):
    assert bench_main(["live", "perf", "--checkpoint", str(tiny_checkpoint), "--steps", "60", "--repeats", "1",
                       "--memory-steps", "2000"]) == 0
    out = capsys.readouterr().out
    assert "+ model online + Rerun file logging every step" in out
    assert "| + model online, TorchScript-traced step |" in out
    assert "step (linetracer-run) |" in out
    assert "| model online, no logging |" in out and "| model online + Rerun file logging |" in out
    assert "Recovered fraction" not in out  # the delay experiment is the report's (report/delay.py)
