"""`linetracer-run --checkpoint CKPT --track NAME --steps N --out DIR`: drive with a predictor online.

    linetracer-run --checkpoint runs/mtafa --track junction --steps 2000 --out runs/live
    linetracer-run --model copy_last --laps 1 --out runs/live-copy-last --rerun none
    linetracer-run --checkpoint runs/mtafa --sensor-delay 5 --compensate --out runs/live-k5
    linetracer-run --checkpoint runs/mtafa --gui --realtime --rerun spawn

Writes DIR/live.rrd (with a layout; `--rerun spawn` / `--rerun connect ADDR` stream to a viewer as well)
and DIR/metrics.json: steps, laps, cross-track error, line losses, the model's and copy-last-frame's
next-frame MSE scored online, the model's per-step latency (median, p99) and the loop's steps/s.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np
import torch

from commandline import run_command
from envs import LineTracerEnv
from live.config import LiveConfig, LiveError
from live.gui import GuiOverlay
from live.loop import LoopConfig, LoopResult, drive
from live.predictors import check_image_shape, load_checkpoint_model, resolve_model
from live.online import OnlineModel
from live.policy import load_policy
from robot import SimConfig, TrackError, controller_config
from robot.tracks import check_track_spec
from viz import LiveLogConfig, LiveLogger, live_blueprint, open_recording, parse_sink

APPLICATION_ID = "linetracer-run"
RRD_NAME = "live.rrd"
METRICS_NAME = "metrics.json"
EPISODE_NAME = "episode.npz"

log = logging.getLogger(__name__)


def make_env(cfg: LiveConfig) -> LineTracerEnv:
    """The env the run drives: the track, the termination timeout, PyBullet's window with --gui."""
    try:
        return LineTracerEnv(track=check_track_spec(cfg.track), track_seed=cfg.track_seed,
                             lost_line_timeout_s=cfg.lost_line_timeout_s, sim_config=SimConfig(gui=cfg.gui))
    except (TrackError, ValueError, OSError) as err:
        raise LiveError(f"--track {cfg.track}: {err}") from None


def footprint_car(env: LineTracerEnv) -> np.ndarray:
    """(H, W, 2) car-frame floor points of the camera's pixel centres, as the simulator samples them."""
    sim_config = env.unwrapped.sim_config
    cam = sim_config.camera
    return cam.footprint_car(cam.mount_m[2] + sim_config.car.wheel_radius_m)


def build_predictors(cfg: LiveConfig, image_shape: tuple[int, int]) -> tuple[OnlineModel, list[OnlineModel], dict]:
    """The driving predictor, the side-by-side baselines, and the driving one's checkpoint facts."""
    model, facts = resolve_model(cfg.checkpoint, cfg.model, image_shape)
    predictor = OnlineModel(model, facts["model"], jit=cfg.jit, native=cfg.native)
    if cfg.compensate and facts["model"] == "copy_last":
        raise LiveError("--compensate needs a model that predicts motion: copy_last's K-step rollout is the "
                        "delayed frame itself (pass --checkpoint)")
    baselines, taken = [], {predictor.label}
    for path in cfg.baselines:
        other, ckpt = load_checkpoint_model(path)
        check_image_shape(other, path, image_shape)
        label, n = ckpt["model_name"], 2
        while label in taken:
            label, n = f"{ckpt['model_name']}#{n}", n + 1
        taken.add(label)
        baselines.append(OnlineModel(other, label, jit=cfg.jit, native=cfg.native))
    return predictor, baselines, facts


def loop_config(cfg: LiveConfig) -> LoopConfig:
    """The loop's share of the command's flags."""
    return LoopConfig(steps=cfg.steps, laps=cfg.laps, seed=cfg.seed, sensor_delay=cfg.sensor_delay,
                      compensate=cfg.compensate, rollout_feed=cfg.rollout_feed, realtime=cfg.realtime,
                      record=cfg.record, progress=cfg.progress)


def _finite(value):
    """JSON has no NaN: non-finite floats become null, recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def run(cfg: LiveConfig) -> dict:
    """Drive as `cfg` says; returns what metrics.json holds."""
    sink_spec = parse_sink(cfg.rerun)
    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    env = make_env(cfg)
    sink = logger = None
    try:
        image_shape = env.observation_space["image"].shape
        predictor, baselines, facts = build_predictors(cfg, image_shape)
        policy = load_policy(cfg.policy, env, cfg.seed, controller_config(cfg.explore))
        out.mkdir(parents=True, exist_ok=True)
        env.reset(seed=cfg.seed)  # builds the simulator, whose client --gui draws into
        track = env.unwrapped.track
        foot = footprint_car(env)
        # Flat baselines (copy_last, lstm) have no attention and no GU: the layout then has no panels for them.
        num_layers, num_units = predictor.num_layers, predictor.num_units
        sink = open_recording(APPLICATION_ID, sink_spec, out / RRD_NAME,
                              live_blueprint(num_layers, num_units, dt_s=env.unwrapped.sim_config.control_dt_s),
                              name=f"{facts['model']} on {track.name}")
        if sink.stream is not None:
            logger = LiveLogger(sink.stream, num_layers=num_layers, num_units=num_units, footprint_car=foot,
                                track_lines=[line.vertices_m for line in track.lines], line_width_m=track.width_m,
                                config=LiveLogConfig(representation_every=cfg.representation_every))
        overlay = GuiOverlay(env.unwrapped.sim.client, foot) if cfg.gui else None
        result = drive(env, policy, predictor, loop_config(cfg), baselines=baselines, logger=logger,
                       overlay=overlay)
    finally:
        if logger is not None:
            logger.close()
        if sink is not None:
            sink.close()
        env.close()
    metrics = {"track": track.name, "policy": cfg.policy or "controller", **result.metrics(),
               "checkpoint": facts, "rerun": str(sink.path) if sink.path is not None else None,
               "config": cfg.to_dict()}
    metrics = _finite(metrics)
    (out / METRICS_NAME).write_text(json.dumps(metrics, indent=1) + "\n")
    if cfg.record:
        save_trace(out / EPISODE_NAME, result)
    return metrics


def save_trace(path: Path, result: LoopResult) -> None:
    """The frames, commands, poses and times the loop saw, under the dataset's key names."""
    np.savez_compressed(path, **result.trace)


def summary_lines(metrics: dict) -> list[str]:
    m, lat = metrics["model"], metrics["model_latency_ms"]

    def num(value, fmt):
        return "n/a" if value is None else format(value, fmt)

    cross_mean, cross_max = metrics["cross_track_mean_m"] * 100, metrics["cross_track_max_m"] * 100
    lines = [
        f"{metrics['track']}: {metrics['steps']} steps, {metrics['laps']} laps "
        f"({num(metrics['laps_driven'], '.2f')} driven)" + (", ended: line lost" if metrics["terminated"] else ""),
        f"cross-track error: mean {cross_mean:.2f} cm, max {cross_max:.2f} cm; line losses {metrics['line_losses']} "
        f"({num(metrics['line_losses_per_lap'], '.2f')} per lap)",
        f"{m['label']} next-frame MSE online: {num(m['mse_soft'], '.5f')} (binary {num(m['mse_binary'], '.5f')}), "
        f"copy-last {num(m['copy_last_mse'], '.5f')} over {m['scored_frames']} frames",
    ]
    for label, b in metrics["baselines"].items():
        lines.append(f"{label} next-frame MSE online: {num(b['mse_soft'], '.5f')} "
                     f"(binary {num(b['mse_binary'], '.5f')})")
    if "delayed_frame_vs_current" in metrics:
        d = metrics["delayed_frame_vs_current"]
        line = (f"delay {metrics['sensor_delay']} steps: the delayed frame's MSE vs the current one "
                f"{num(d['mse_binary'], '.5f')}")
        if "compensated_vs_current" in metrics:
            c = metrics["compensated_vs_current"]
            line += f", the compensated prediction's {num(c['mse_binary'], '.5f')} (soft {num(c['mse_soft'], '.5f')})"
        lines.append(line)
    lines.append(f"model step: median {num(lat['median_ms'], '.3f')} ms, p99 {num(lat['p99_ms'], '.3f')} ms"
                 f"{' (TorchScript)' if m['traced'] else ''}; loop {num(metrics['steps_per_s'], ',.0f')} steps/s")
    return lines


def main(argv: list[str] | None = None) -> int:
    return run_command(APPLICATION_ID, LiveConfig, argv, _run_and_print)


def _run_and_print(cfg: LiveConfig) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    metrics = run(cfg)
    for line in summary_lines(metrics):
        print(line)
    written = [str(Path(cfg.out) / METRICS_NAME)] + ([metrics["rerun"]] if metrics["rerun"] else [])
    print("wrote " + ", ".join(written))


if __name__ == "__main__":
    raise SystemExit(main())
