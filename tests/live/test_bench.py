"""`linetracer-bench live` runs end to end on a tiny budget (its figures are checked by reading them, not here)."""

from bench.cli import main as bench_main


def test_live_benchmark_perf_and_delay_tables(tiny_checkpoint, capsys):
    assert bench_main(["live", "all", "--checkpoint", str(tiny_checkpoint), "--steps", "60", "--repeats", "1",
                       "--memory-steps", "2000", "--tracks", "base", "--delays", "0,2", "--laps", "0",
                       "--max-steps", "60"]) == 0
    out = capsys.readouterr().out
    assert "+ model online + Rerun file logging every step" in out
    assert "| model online, no logging |" in out and "| model online + Rerun file logging |" in out
    assert "| base | 2 | compensated |" in out and "| base | 0 | undelayed |" in out
    assert "Recovered fraction" in out
