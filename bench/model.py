"""`linetracer-bench model`: parameter count, online step latency and training throughput of every model.

- Online step: batch 1, one thread, `torch.inference_mode`, `step()` as the closed loop calls it (no
  internals); median and p99 of 2000 calls after a warm-up. Goal for mtafa: <= 0.5 ms median.
- Training: forward + backward + Adam step at batch 32 x T = 20 on two threads, in sequences/s.
  Goal for mtafa: >= 100 sequences/s. copy_last has nothing to train.
- `--online-forms`: the mtafa online step in each form it can run in, interleaved block by block on one
  thread: eager (`step_once`), the frozen TorchScript trace, the C step `linetracer-run` uses
  (live/native.py), and torch.compile (inductor) with its Python and its C++ wrapper; per form the median,
  the ratio to the trace, the set-up time and the largest difference from eager over the timed steps (output
  and state). Needs a C compiler for the C step, a C++ one for the compiled forms.
- `--heads`: trains mtafa with the residual and the direct head on the same synthetic line sequences and
  compares their held-out error with copy-last-frame's.

The machine may be shared and other processes only ever add time, so each figure is the best of five
timed blocks, and the load average is printed with them.
"""

import dataclasses
import os
import time
from collections.abc import Iterator

import torch

from model import MODEL_NAMES, PRESETS, build_model
from bench.args import ArgumentParser

STEP_GOAL_MS = 0.5
ONLINE_GOAL_MS = 0.3  # the training-speed issue's goal for the online step
TRAIN_GOAL_SEQ_S = 100.0


def synthetic_sequences(count: int, steps: int, seed: int = 0, image_shape: tuple[int, int] = (8, 12),
                        dt_s: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:
    """A two-pixel-wide line seen by a car that steers to follow it, with noisy wheel commands: frames
    (B, T, 1, H, W) in {0, 1}, actions (B, T, 2) wheel velocities in rad/s, actions[:, k] acting between
    frames k and k + 1. About 2% of the pixels change per step, and the command tells which way."""
    gen = torch.Generator().manual_seed(seed)
    height, width = image_shape
    rows = torch.arange(height) + 0.5 - height / 2  # (H,) relative to the middle row
    cols = torch.arange(width) + 0.5  # (W,)
    offset_px = width / 2 + (torch.rand(count, generator=gen) - 0.5) * 4  # line centre at the middle row
    slope_px = torch.rand(count, generator=gen) - 0.5  # columns per row
    curvature = torch.zeros(count)
    noise = torch.zeros(count, 2)
    frames, actions = [], []
    for _ in range(steps):
        centre = offset_px[:, None] + slope_px[:, None] * rows  # (B, H)
        frames.append(((cols - centre[:, :, None]).abs() < 1.0).float()[:, None])  # (B, 1, H, W)
        error_px = offset_px - width / 2
        noise = 0.9 * noise + 0.6 * torch.randn(count, 2, generator=gen)
        wheel_vel_rad_s = torch.stack([8.0 + 0.8 * error_px, 8.0 - 0.8 * error_px], 1) + noise
        wheel_vel_rad_s = wheel_vel_rad_s.clamp(0.0, 15.0)  # (B, 2) left, right
        actions.append(wheel_vel_rad_s)
        yaw_rate_rad_s = 0.3 * (wheel_vel_rad_s[:, 1] - wheel_vel_rad_s[:, 0])
        speed_m_s = 0.015 * wheel_vel_rad_s.sum(1)
        curvature = 0.98 * curvature + 0.06 * torch.randn(count, generator=gen)
        # Turning moves the line sideways in the image; driving along a slanted line does too.
        offset_px = (offset_px + (-6.0 * yaw_rate_rad_s + 20.0 * speed_m_s * slope_px) * dt_s).clamp(1, width - 1)
        slope_px = (slope_px + (-yaw_rate_rad_s + 5.0 * speed_m_s * curvature) * dt_s).clamp(-1.5, 1.5)
    return torch.stack(frames, 1), torch.stack(actions, 1)


def step_latency_ms(model: torch.nn.Module, steps: int, warmup: int, return_internals: bool = False,
                    blocks: int = 5) -> tuple[float, float]:
    """(median, p99) of one online step at batch 1 on one thread, from the block of `steps` calls with the
    lowest median: other processes on a shared machine only ever add time."""
    torch.set_num_threads(1)
    frames, actions = synthetic_sequences(1, warmup + blocks * steps, seed=1)
    times = []
    with torch.inference_mode():
        state = model.init_state(1)
        for k in range(frames.shape[1]):
            start = time.perf_counter()
            _, state, _ = model.step(frames[:, k], actions[:, k], state, return_internals=return_internals)
            times.append(time.perf_counter() - start)
    best = min((sorted(times[warmup + b * steps:warmup + (b + 1) * steps]) for b in range(blocks)),
               key=lambda block: block[len(block) // 2])
    return 1e3 * best[len(best) // 2], 1e3 * best[int(0.99 * (len(best) - 1))]


def training_seq_s(model: torch.nn.Module, batch: int, steps: int, iterations: int, threads: int,
                   blocks: int = 5) -> float | None:
    """Forward + backward + Adam step throughput, the best of `blocks` timed blocks; None without parameters."""
    parameters = [p for p in model.parameters() if p.requires_grad]
    if not parameters:
        return None
    torch.set_num_threads(threads)
    frames, actions = synthetic_sequences(batch, steps, seed=2)
    optimizer = torch.optim.Adam(parameters, lr=1e-3)

    def iterate() -> None:
        loss = model(frames, actions).loss
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    iterate()
    iterate()
    rates = []
    for _ in range(blocks):
        start = time.perf_counter()
        for _ in range(iterations):
            iterate()
        rates.append(batch * iterations / (time.perf_counter() - start))
    return max(rates)


def online_forms(model: torch.nn.Module, steps: int, warmup: int, blocks: int = 5,
                 compiled: bool = True) -> list[dict]:
    """The online step of `model` (batch 1, no internals) in each form, timed interleaved: rows of form,
    median_ms (the best block's), setup_s and max_diff (largest |output - eager output| over the last block)."""
    from live.online import OnlineModel, _StepModule  # bench is the top layer; only this option needs live/
    from model.interface import flatten_state

    torch.set_num_threads(1)
    model = model.eval()
    frames, actions = synthetic_sequences(1, warmup + steps, seed=1)
    with torch.no_grad():
        leaves, spec = flatten_state(model.init_state(1))
        eager = _StepModule(model, spec, 0).eval()
        eager(frames[:, 0], actions[:, 0], *leaves)  # builds the step's matrices, which torch.compile reads
        forms = {"eager": (eager, 0.0, list)}  # form: (step, set-up seconds, its state -> the model's leaves)
        t0 = time.perf_counter()
        online = OnlineModel(model, "traced", jit=True, native=False)
        if online.traced:
            forms["TorchScript trace"] = (online._plain, time.perf_counter() - t0, list)
        t0 = time.perf_counter()
        online = OnlineModel(model, "native", jit=True)
        if online.form == "native":
            forms["C step (linetracer-run)"] = (online._plain, time.perf_counter() - t0, online._native.unpack)
        else:
            print("C step: not available (no C compiler?)")
        if compiled:
            import torch._inductor.config as inductor_config

            for label, cpp in (("torch.compile", False), ("torch.compile, C++ wrapper", True)):
                torch._dynamo.reset()
                t0 = time.perf_counter()
                try:
                    with inductor_config.patch(cpp_wrapper=cpp):
                        fn = torch.compile(_StepModule(model, spec, 0).eval(), dynamic=False, fullgraph=True)
                        fn(frames[:, 0], actions[:, 0], *leaves)
                except Exception as err:  # no compiler toolchain, or an inductor failure: reported, not fatal
                    print(f"{label}: not available ({str(err).splitlines()[0][:120]})")
                    continue
                forms[label] = (fn, time.perf_counter() - t0, list)
        reference = []
        state = list(leaves)
        for k in range(frames.shape[1]):
            out = eager(frames[:, k], actions[:, k], *state)
            reference.append(out)
            state = list(out[1:])
        best = {name: float("inf") for name in forms}
        diff = {name: 0.0 for name in forms}
        for _ in range(blocks):
            for name, (fn, _, unpack) in forms.items():
                state, times = list(leaves), []
                for k in range(frames.shape[1]):
                    start = time.perf_counter()
                    out = fn(frames[:, k], actions[:, k], *state)
                    times.append(time.perf_counter() - start)
                    tried = [out[0], *unpack(out[1:])]
                    diff[name] = max(diff[name], max(float((a - b).abs().max()) for a, b in zip(tried, reference[k])))
                    state = list(out[1:])
                times = sorted(times[warmup:])
                best[name] = min(best[name], 1e3 * times[len(times) // 2])
    return [{"form": name, "median_ms": best[name], "setup_s": setup, "max_diff": diff[name]}
            for name, (_, setup, _) in forms.items()]


def compare_heads(config, iterations: int, batch: int, steps: int, seed: int) -> Iterator[dict]:
    """Train mtafa with each head on the same data; held-out errors against copy-last-frame, a row at a time."""
    train_frames, train_actions = synthetic_sequences(512, steps, seed=seed)
    test_frames, test_actions = synthetic_sequences(128, steps, seed=seed + 1)
    torch.set_num_threads(2)
    yield {"model": "copy_last", "seconds": 0.0,
           **_test_errors(build_model("copy_last", config), test_frames, test_actions)}
    for head in ("residual", "direct"):
        torch.manual_seed(seed)
        model = build_model("mtafa", dataclasses.replace(config, head=head))
        optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
        gen = torch.Generator().manual_seed(seed)
        start = time.perf_counter()
        for _ in range(iterations):
            index = torch.randint(0, len(train_frames), (batch,), generator=gen)
            loss = model(train_frames[index], train_actions[index]).loss
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
        yield {"model": f"mtafa, {head} head", "seconds": time.perf_counter() - start,
               **_test_errors(model, test_frames, test_actions)}


def _test_errors(model: torch.nn.Module, frames: torch.Tensor, actions: torch.Tensor) -> dict:
    with torch.no_grad():
        output = model(frames, actions)
    wrong = (output.predictions[:, 1:] > 0.5).float() != frames[:, 1:]  # (B, T-1, C, H, W)
    changed = frames[:, 1:] != frames[:, :-1]
    return {"frame_error": output.frame_error.item(), "wrong_pixels": wrong.float().mean().item(),
            "wrong_changed": wrong[changed].float().mean().item()}


def main(argv: list[str] | None = None) -> int:
    parser = ArgumentParser(prog="linetracer-bench model", description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="table1", choices=sorted(PRESETS))
    parser.add_argument("--models", nargs="+", default=list(MODEL_NAMES), choices=MODEL_NAMES)
    parser.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run, noisier figures)")
    parser.add_argument("--online-forms", action="store_true",
                        help="time mtafa's online step eager, traced and under torch.compile (minutes: compiles)")
    parser.add_argument("--heads", action="store_true", help="also compare the residual and the direct head")
    parser.add_argument("--head-iterations", type=int, default=1500, help="Adam steps per head")
    args = parser.parse_args(argv)
    config = PRESETS[args.preset]
    step_count, warmup, train_iterations = (200, 50, 1) if args.quick else (2000, 300, 3)

    print(f"model benchmark, preset {args.preset!r}, torch {torch.__version__}, "
          f"load average {os.getloadavg()[0]:.2f}")
    results = {}
    for name in args.models:
        torch.manual_seed(0)
        model = build_model(name, config)
        median_ms, p99_ms = step_latency_ms(model, step_count, warmup)
        rate = training_seq_s(model, batch=32, steps=20, iterations=train_iterations, threads=2)
        results[name] = (sum(p.numel() for p in model.parameters()), median_ms, p99_ms, rate)

    reference = results.get("lstm")
    print("\n| model | parameters | step median (ms) | step p99 (ms) | train (seq/s) | step / lstm | train / lstm |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, (count, median_ms, p99_ms, rate) in results.items():
        rate_text = f"{rate:.0f}" if rate is not None else "-"
        step_ratio = f"{median_ms / reference[1]:.2f}" if reference else "-"
        train_ratio = f"{rate / reference[3]:.2f}" if reference and rate is not None else "-"
        print(f"| {name} | {count} | {median_ms:.3f} | {p99_ms:.3f} | {rate_text} | {step_ratio} | {train_ratio} |")
    if "mtafa" in results:
        _, median_ms, _, rate = results["mtafa"]
        torch.manual_seed(0)
        internals_ms, _ = step_latency_ms(build_model("mtafa", config), step_count, warmup, return_internals=True)
        print(f"\nmtafa goals: step {median_ms:.3f} ms (goal <= {STEP_GOAL_MS}), "
              f"training {rate:.0f} seq/s (goal >= {TRAIN_GOAL_SEQ_S:.0f}); "
              f"step with internals {internals_ms:.3f} ms")
    print(f"load average after: {os.getloadavg()[0]:.2f}")

    if args.online_forms:
        torch.manual_seed(0)
        rows = online_forms(build_model("mtafa", config), step_count, warmup, compiled=not args.quick)
        traced = next((r["median_ms"] for r in rows if r["form"] == "TorchScript trace"), None)
        print(f"\nmtafa online step by form (batch 1, one thread, interleaved; goal <= {ONLINE_GOAL_MS} ms)")
        print("\n| form | median (ms) | / trace | set-up (s) | max abs diff from eager |")
        print("|---|---:|---:|---:|---:|")
        for r in rows:
            ratio = f"{r['median_ms'] / traced:.2f}" if traced else "-"
            print(f"| {r['form']} | {r['median_ms']:.3f} | {ratio} | {r['setup_s']:.1f} | {r['max_diff']:.2g} |")

    if args.heads:
        iterations = 50 if args.quick else args.head_iterations
        print(f"\nhead comparison: mtafa trained {iterations} Adam steps at batch 16 x T = 20 on synthetic line "
              "sequences, errors on 128 held-out sequences (t >= 1)")
        print("\n| model | train (s) | frame error (Eq 8 mean) | wrong pixels (> 0.5) | wrong of the changed pixels |")
        print("|---|---:|---:|---:|---:|")
        for row in compare_heads(config, iterations, batch=16, steps=20, seed=0):
            print(f"| {row['model']} | {row['seconds']:.0f} | {row['frame_error']:.5f} | {row['wrong_pixels']:.5f} "
                  f"| {row['wrong_changed']:.3f} |", flush=True)
    return 0
