"""`linetracer-bench train`: training throughput with and without Rerun logging, and evaluation
throughput, in one run on a small freshly collected dataset.

Rows: training steps/s, sequences/s and frames/s with `--rerun none` and with the default file sink at
the default logging interval (losses every step, a validation sequence with the GU representations
every `--log-every` steps); the logging cost as a fraction of training time; evaluation frames/s.

`--busy`: instead, training's rate alone and beside one busy process (a spinning Python loop) at the
automatic thread count (train/threads.py) and at 2 threads, interleaved, as the ratio busy / alone of each
(the goal on 2 cores: >= 0.4 at the default).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from collect.config import CollectConfig
from collect.runner import run as collect
from train.config import TrainConfig
from viz.training_view import TrainingView
from train.evaluate import EvalConfig
from train.evaluate import run as evaluate
from train.threads import resolve_threads
from train.trainer import run as train
from bench.args import ArgumentParser
from bench.roofline import ROOFLINE_MODELS, main_roofline

_SPIN = "while True: pass"


def _dataset(given: Path | None, tmp: Path) -> Path:
    """`given`, or a small dataset collected into `tmp`."""
    if given is not None:
        return given
    data = tmp / "data.zarr"
    collect(CollectConfig(out=str(data), variants="base,junction", episodes=3, steps=600, progress=False))
    return data


def busy_rows(data: Path, tmp: Path, steps: int, repeats: int) -> list[tuple[str, float, float, float]]:
    """(label, alone seq/s, busy seq/s, ratio) for the automatic thread count and for 2 threads: medians of
    `repeats` interleaved alone / beside-a-spinning-process pairs."""
    rows = []
    for label, threads in ((f"automatic ({resolve_threads(0)} thread(s))", 0), ("2 threads", 2)):
        alone, busy = [], []
        for repeat in range(repeats):
            base = TrainConfig(data=data, out=tmp / f"alone-{threads}-{repeat}", steps=steps, rerun="none",
                               progress=False, threads=threads, eval_every=steps, log_every=0)
            alone.append(train(base).sequences_per_s)
            spinner = subprocess.Popen([sys.executable, "-c", _SPIN])
            try:
                busy.append(train(replace(base, out=tmp / f"busy-{threads}-{repeat}")).sequences_per_s)
            finally:
                spinner.kill()
                spinner.wait()
        a, b = statistics.median(alone), statistics.median(busy)
        rows.append((label, a, b, b / a))
    return rows


@contextmanager
def _timed_logging():
    """Accumulate the wall time spent logging to Rerun (the training logger's calls, opening the sink and
    stepping the logged sequence through the model included) in [0]."""
    import train.trainer as trainer

    spent = [0.0]
    names = ("log_train_loss", "log_validation_loss", "log_activity", "log_validation_sequence", "close")
    originals = {name: getattr(TrainingView, name) for name in names}
    functions = {name: getattr(trainer, name) for name in ("open_view", "log_sequence")}

    def timed(fn):
        def wrapper(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - t0
        return wrapper

    for name, fn in originals.items():
        setattr(TrainingView, name, timed(fn))
    for name, fn in functions.items():
        setattr(trainer, name, timed(fn))
    try:
        yield spent
    finally:
        for name, fn in originals.items():
            setattr(TrainingView, name, fn)
        for name, fn in functions.items():
            setattr(trainer, name, fn)


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="linetracer-bench train", description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="dataset to use (default: collect a small one)")
    parser.add_argument("--steps", type=int, default=500, help="training steps per timed run")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved timed runs per row (best is kept)")
    parser.add_argument("--log-every", type=int, default=500, help="as linetracer-train --log-every")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: automatic)")
    parser.add_argument("--busy", action="store_true", help="measure training beside one busy process instead")
    parser.add_argument("--roofline", action="store_true",
                        help="instead: per model, FLOPs per frame, training frames/s and the fraction of a dense "
                             "convolution's FLOP/s on the same core (bench/roofline.py)")
    parser.add_argument("--models", nargs="+", default=list(ROOFLINE_MODELS), choices=ROOFLINE_MODELS,
                        help="with --roofline: the models")
    parser.add_argument("--batch", type=int, default=None, help="with --roofline: batch (default: the trainer's)")
    parser.add_argument("--window", type=int, default=None, help="with --roofline: chunk frames (default: the trainer's)")
    parser.add_argument("--blocks", type=int, default=5, help="with --roofline: timed blocks per model (best kept)")
    parser.add_argument("--seconds", type=float, default=2.0, help="with --roofline: seconds per timed block")
    args = parser.parse_args(argv)
    if args.roofline:
        if args.blocks < 1 or args.seconds <= 0 or (args.batch is not None and args.batch < 1) or (
                args.window is not None and args.window < 2):
            parser.error("--blocks and --batch must be >= 1, --window >= 2, --seconds > 0")
        return main_roofline(args.models, args.batch, args.window, args.blocks, args.seconds)
    if args.busy:
        with tempfile.TemporaryDirectory(prefix="linetracer-bench-train-") as tmp:
            tmp = Path(tmp)
            rows = busy_rows(_dataset(args.data, tmp), tmp, args.steps, args.repeats)
        print(f"{args.steps} steps per run, median of {args.repeats} interleaved pairs\n")
        print("| threads | alone sequences/s | beside a busy process | busy / alone |")
        print("|---|---:|---:|---:|")
        for label, a, b, ratio in rows:
            print(f"| {label} | {a:.1f} | {b:.1f} | {ratio:.2f} |")
        return 0
    with tempfile.TemporaryDirectory(prefix="linetracer-bench-train-") as tmp:
        tmp = Path(tmp)
        data = _dataset(args.data, tmp)
        base = TrainConfig(data=data, out=tmp / "none", steps=args.steps, rerun="none", progress=False,
                           threads=args.threads, eval_every=max(args.steps // 2, 1), log_every=args.log_every)
        configs = (("no logging", base),
                   ("Rerun file, default interval", replace(base, out=tmp / "file", rerun="file")))
        best: dict[str, tuple[float, float]] = {}
        logging_s = []
        # Interleaved repeats, best of each: one run of each is at the mercy of whatever else the machine does.
        for repeat in range(args.repeats):
            for label, cfg in configs:
                run_cfg = replace(cfg, out=Path(f"{cfg.out}-{repeat}"))
                with _timed_logging() as spent:
                    result = train(run_cfg)  # result.seconds: the training loop alone, logging included
                if cfg.rerun != "none":
                    logging_s.append(spent[0] / result.seconds)
                if label not in best or result.seconds < best[label][0]:
                    best[label] = (result.seconds, result.sequences_per_s)
        rows = [(label, *best[label]) for label, _ in configs]
        t0 = time.perf_counter()
        report = evaluate(EvalConfig(checkpoint=tmp / "none-0", data=data, out=tmp / "eval.json", threads=args.threads))
        eval_s = time.perf_counter() - t0
    print(f"{args.steps} steps of batch {base.batch} x {base.window} frames, {resolve_threads(args.threads)} threads\n")
    print("| training | loop s | sequences/s | frames/s |")
    print("|---|---:|---:|---:|")
    for label, wall, seqs in rows:
        print(f"| {label} | {wall:.1f} | {seqs:.1f} | {seqs * base.window:.0f} |")
    cost = rows[1][1] / rows[0][1] - 1
    print(f"\nRerun logging cost: {cost:+.1%} of training time, best of {args.repeats} interleaved runs each; "
          f"time spent inside the logging calls: {min(logging_s):.1%} to {max(logging_s):.1%} of the loop "
          "(goal < 5%)")
    frames = sum(m["frames"]["scored"] for m in report["models"].values())
    print(f"evaluation: {frames} scored frames over {len(report['models'])} models (with rollouts) in {eval_s:.1f} s "
          f"= {frames / eval_s:.0f} frames/s")
    return 0
